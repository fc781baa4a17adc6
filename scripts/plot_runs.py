"""Training curves from TensorBoard event files: `python scripts/plot_runs.py RUN_DIR [RUN_DIR ...] --out PNG`."""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

PANELS = [
    ("Train/mean_reward", "mean episode reward"),
    ("Train/mean_episode_length", "mean episode length (steps)"),
    ("/Curriculum/terrain_level", "mean terrain level"),
    ("/Curriculum/level_stairs_up", "mean level, up-stairs tiles (0.13 m = 7.6)"),
    ("/Episode_Reward/tracking_lin_vel", "lin. velocity tracking (per s)"),
    ("Gate/rate", "VAE gate rate (fraction E <= tau)"),
    ("Perf/total_fps", "env steps / s"),
    ("/Curriculum/promoted_share", "share of ended episodes promoted"),
    ("/Episode_Reward/action_rate", "action-rate penalty (per s)"),
    ("Agent/percep/mean_action_std", "perceptive action std (stage 2)"),
]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+")
    p.add_argument("--labels", nargs="*")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    labels = args.labels or args.runs
    fig, axes = plt.subplots(3, 4, figsize=(17, 9.5))
    for i, (run, label) in enumerate(zip(args.runs, labels)):
        ea = EventAccumulator(run, size_guidance={"scalars": 0})
        ea.Reload()
        tags = set(ea.Tags()["scalars"])
        for ax, (tag, title) in zip(axes.flat, PANELS):
            ax.set_title(title, fontsize=10)
            if tag in tags:
                ev = ea.Scalars(tag)
                ax.plot([e.step for e in ev], [e.value for e in ev], color=f"C{i}")
    for ax in axes.flat:
        ax.set_xlabel("iteration", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(PANELS):]:
        ax.axis("off")
    for i, label in enumerate(labels):
        axes.flat[0].plot([], [], color=f"C{i}", label=label)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)


if __name__ == "__main__":
    main()
