"""Training curves from TensorBoard event files: `python scripts/plot_runs.py RUN_DIR [RUN_DIR ...] --out PNG`;
`--levels`: one panel per run with the mean curriculum level of each terrain type (/Curriculum/level_<type>);
`--save-curves FILE ...`: each run's plotted curves as a small JSON (FILE ends in .curves.json, or .curves.json.xz
compressed, as docs/runs/ keeps them) that a later call
takes in place of the run; `--summary`: JSON of each run's panel tags, per-type levels and reward terms (first and
last value, and the mean of the last tenth of the run), and the share of iterations whose PPO rate sat at the
KL-adaptive floor, to read a run's progress without the plots."""

from __future__ import annotations

import argparse
import json
import lzma
import sys
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from mbc_rl.png import write_palette_png  # noqa: E402

LEARNING_RATE = "Loss/learning_rate"  # rsl-rl's tag
LR_FLOOR = 1e-5  # the KL-adaptive rate's lower bound (mbc_rl/algorithms/ppo_base.py LR_MIN; a test keeps them equal)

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


class Point(NamedTuple):
    step: int
    value: float


CURVES_SUFFIXES = (".curves.json", ".curves.json.xz")  # a run's plotted curves (`--save-curves`); .xz: a fifth the size


def _curves_open(path: str, mode: str):
    return lzma.open(path, mode) if path.endswith(".xz") else open(path, mode)


def scalars(run: str) -> dict[str, list]:
    """A run's scalars by tag: from its TensorBoard events, or from a `--save-curves` file (event files stay on the
    machine that trained; the curves file redraws a figure later, beside new runs)."""
    if run.endswith(CURVES_SUFFIXES):
        with _curves_open(run, "rt") as f:
            return {tag: [Point(*p) for p in points] for tag, points in json.load(f).items()}
    ea = EventAccumulator(run, size_guidance={"scalars": 0})
    ea.Reload()
    return {tag: ea.Scalars(tag) for tag in ea.Tags()["scalars"]}


def save_curves(run: str, out: str) -> None:
    """The panels' and per-type levels' curves of one run, 5 significant digits: a figure's data in ~10 KB."""
    if not out.endswith(CURVES_SUFFIXES):
        raise SystemExit(f"--save-curves: {out} must end in {' or '.join(CURVES_SUFFIXES)} (so plot_runs reads it "
                         "back as a run)")
    wanted = {tag for tag, _ in PANELS}
    curves = {tag: [[e.step, float(f"{e.value:.5g}")] for e in ev] for tag, ev in sorted(scalars(run).items())
              if tag in wanted or tag.startswith("/Curriculum/level_")}
    with _curves_open(out, "wt") as f:
        f.write(json.dumps(curves, separators=(",", ":")) + "\n")


def plot_levels(runs: list[str], labels: list[str], out: str) -> None:
    """Where the curriculum stalls: a mean over all tiles hides a type that lags."""
    fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 4.2), squeeze=False)
    for ax, run, label in zip(axes.flat, runs, labels):
        for tag, ev in sorted(scalars(run).items()):
            if tag.startswith("/Curriculum/level_"):
                ax.plot([e.step for e in ev], [e.value for e in ev], label=tag.removeprefix("/Curriculum/level_"))
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylabel("mean level (0-9)", fontsize=8)
        ax.set_ylim(0, 9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    write_palette_png(fig, out)


def adaptive_rate(run: str) -> bool:
    """Whether the run's PPO rate was KL-adaptive (its train_cfg.json; no file: assumed): a fixed rate (stage 2's
    1e-5 blind rate) sits at the floor by the table, not by the rule."""
    cfg = Path(run) / "train_cfg.json"
    if not cfg.is_file():
        return True
    return json.loads(cfg.read_text())["train"]["algorithm"].get("schedule") == "adaptive"


def summary(run: str) -> dict:
    """{tag: {first, last, last_tenth_mean, steps}} for the panels, the per-type levels and the reward terms."""
    out = {}
    wanted = {tag for tag, _ in PANELS}
    adaptive = adaptive_rate(run)
    for tag, ev in sorted(scalars(run).items()):
        if tag in wanted or tag.startswith(("/Curriculum/level_", "/Episode_Reward/")):
            tail = ev[-max(1, len(ev) // 10):]
            out[tag] = {"first": [ev[0].step, round(ev[0].value, 4)], "last": [ev[-1].step, round(ev[-1].value, 4)],
                        "last_tenth_mean": round(sum(e.value for e in tail) / len(tail), 4)}
        elif tag == LEARNING_RATE and ev and adaptive:  # the share at the floor: the rule's sign of a stuck update
            out["lr_at_floor_share"] = round(sum(e.value <= LR_FLOOR * 1.001 for e in ev) / len(ev), 4)
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+")
    p.add_argument("--labels", nargs="*")
    p.add_argument("--levels", action="store_true", help="per-type curriculum levels instead of the curves")
    p.add_argument("--summary", action="store_true", help="print JSON of the last values instead of plotting")
    p.add_argument("--out", help="PNG (required unless --summary)")
    p.add_argument("--best", metavar="TAG", help="print the run with the highest last-tenth mean of TAG, e.g. "
                   "/Curriculum/level_stairs_up (a device call goes on with the winner of an A/B)")
    p.add_argument("--save-curves", nargs="*", metavar="FILE", help=f"write each run's curves to FILE (one per run, "
                   f"ending in .curves.json, or .curves.json.xz compressed), which later calls take as a run")
    args = p.parse_args()
    if args.save_curves:
        if len(args.save_curves) != len(args.runs):
            p.error(f"--save-curves takes one file per run ({len(args.runs)}), got {len(args.save_curves)}")
        for run, out in zip(args.runs, args.save_curves):
            save_curves(run, out)
        if not args.out:
            return
    if args.best:
        values = {run: summary(run).get(args.best) for run in args.runs}  # a tag's dict, or a share (a number)
        means = {run: v.get("last_tenth_mean") if isinstance(v, dict) else v for run, v in values.items()}
        scored = {run: m for run, m in means.items() if m is not None}
        if not scored:
            raise SystemExit(f"no run logged {args.best} (runs: {', '.join(args.runs)})")
        print(f"{max(scored, key=scored.get)}", flush=True)
        return print(json.dumps(scored), file=sys.stderr)
    if args.summary:
        runs = [f"{json.dumps(run)}: {{\n" + ",\n".join(f"  {json.dumps(tag)}: {json.dumps(v)}" for tag, v in
                                                 summary(run).items()) + "\n}" for run in args.runs]
        return print("{" + ",\n".join(runs) + "}")  # JSON, one tag a line
    if not args.out:
        p.error("--out PNG is required unless --summary")
    labels = args.labels or args.runs
    if args.levels:
        return plot_levels(args.runs, labels, args.out)
    fig, axes = plt.subplots(3, 4, figsize=(17, 9.5))
    for i, run in enumerate(args.runs):
        curves = scalars(run)
        for ax, (tag, title) in zip(axes.flat, PANELS):
            ax.set_title(title, fontsize=10)
            if tag in curves:
                ax.plot([e.step for e in curves[tag]], [e.value for e in curves[tag]], color=f"C{i}")
    for ax in axes.flat:
        ax.set_xlabel("iteration", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(PANELS):]:
        ax.axis("off")
    for i, label in enumerate(labels):
        axes.flat[0].plot([], [], color=f"C{i}", label=label)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    write_palette_png(fig, args.out)


if __name__ == "__main__":
    main()
