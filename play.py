"""Watch the MBC controller walk, and lose its height map on purpose.

    python play.py --drop-heightmap-at 5s --terrain stairs --num-envs 16 --duration 20s --device cpu --out out/play
    python play.py --run NAME | --checkpoint PATH | --random-init [--viewer]

Both agents act (summed action), x command 1 m/s, heading +x; from the drop time (`5s` or a step count like `250`)
the height map is exactly zero for the rest of the run. Writes under --out: play.mp4 (one robot, tracking camera,
headless; a corner square is green while perception is on, red after the drop), play.png (x displacement, speed vs
command, roll / pitch, |a_blind| and |a_percep|, the VAE gate E <= tau, drop marked) and play.json (falls before /
after the drop, mean x displacement, fraction still walking forward after the drop). Without --checkpoint / --run
it uses the shipped policy (resources/policies/go2_mbc/, manifest: stage 2, else stage 1) or says how to train one.
--percep-off-after-drop (an ablation) also zeroes the perceptive agent's action from the drop on: the blind agent alone.
--stair-rise M replaces the stairs' 0.13 m riser (play.json: stair_rise_m), to find how high a riser it climbs.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from mbc_rl.render import choose_gl_backend

choose_gl_backend()  # before mujoco is imported anywhere

import torch  # noqa: E402

from configs.overrides import parse_set_args  # noqa: E402
from mbc_rl import metrics  # noqa: E402
from mbc_rl.card import card_name  # noqa: E402
from mbc_rl.controller import MbcController, add_controller_args, controller_from_args  # noqa: E402
from mbc_rl.rollout import STAIRS, make_protocol_env, play_terrain, rollout  # noqa: E402

TERRAINS = ("stairs", "stairs_down", "discrete", "gap", "pit", "pillars", "mixed", "flat")
POLICY_DT = 0.02  # s per policy step (env: sim.dt 0.005 x decimation 4); checked against the env below


def parse_time(text: str, dt: float = POLICY_DT) -> int:
    """'5s' / '2.5s' -> policy steps at dt; '250' -> 250 steps."""
    text = text.strip().lower()
    try:
        return int(round(float(text[:-1]) / dt)) if text.endswith("s") else int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds like '5s' or a step count like '250', got {text!r}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="go2_mbc")
    add_controller_args(p)
    p.add_argument("--drop-heightmap-at", type=parse_time, default=None, metavar="TIME",
                   help="'5s' or a step count; default: perception stays on")
    p.add_argument("--percep-off-after-drop", action="store_true",
                   help="ablation: from the drop on the perceptive agent's action is zero too (the blind agent alone)")
    p.add_argument("--terrain", default="stairs", choices=TERRAINS)
    p.add_argument("--stair-rise", type=float, default=None, metavar="M",
                   help="riser height (m) of the stairs terrains; default the protocol's 0.13")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--duration", type=parse_time, default=parse_time("20s"), metavar="TIME", help="'20s' or steps")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="out/play")
    p.add_argument("--viewer", action="store_true", help="MuJoCo's interactive viewer (needs a display)")
    p.add_argument("--video-env", type=int, default=0, help="which robot the video and viewer follow")
    p.add_argument("--video-fps", type=float, default=25.0)
    p.add_argument("--video-size", default="320x240", help="WIDTHxHEIGHT")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override, e.g. --set heightmap_noise.enabled=False (repeatable)")
    args = p.parse_args(argv)
    if args.drop_heightmap_at is not None and not 0 <= args.drop_heightmap_at <= args.duration:
        p.error(f"--drop-heightmap-at ({args.drop_heightmap_at} steps) must lie within --duration "
                f"({args.duration} steps)")
    if args.percep_off_after_drop and args.drop_heightmap_at is None:
        p.error("--percep-off-after-drop needs --drop-heightmap-at TIME (when to switch the perceptive agent off)")
    if not 0 <= args.video_env < args.num_envs:
        p.error(f"--video-env must be in [0, {args.num_envs})")
    try:
        args.field = play_terrain(args.terrain, args.stair_rise)
    except ValueError as error:
        p.error(f"--stair-rise: {error}")
    return args


def nanmean(values: torch.Tensor) -> float | None:
    return None if values.isnan().all() else values.nanmean().item()


def kept_walking(traj, window: slice) -> tuple[dict, torch.Tensor]:
    """The protocol's metrics on the states in `window`, and per robot whether it kept walking there: no fall, no
    stuck window, no fault (`success`) and ahead at the window's end of where it began."""
    x = traj.x[window]
    m = metrics.perception_failure_metrics(x, traj.roll[window], traj.pitch[window], traj.reset[window], traj.dt)
    return m, m["success"] & (x[-1] > x[0])


def summary(traj, drop: int | None) -> dict:
    """Falls (first roll/pitch > 1.3 per robot) before / after the drop, mean x displacement up to each robot's
    first fall, and the share of robots alive at the drop that kept walking: no fall, no stuck window (< 0.1 m in
    2 s, metrics.py) and forward progress, all counted from the drop on (and the share of all robots that walked
    so up to the drop)."""
    fall = metrics.first_true(metrics.tilted(traj.roll, traj.pitch))
    end = torch.minimum(fall, metrics.first_true(traj.reset))
    settled = min(metrics.window_steps(traj.dt, 1.0), traj.steps)  # gait numbers from 1 s on, past the settling
    out = {"robots": traj.x.shape[1], "steps": traj.steps, "dt": traj.dt, "drop_step": drop,
           "drop_time_s": None if drop is None else drop * traj.dt,
           "falls_total": int((fall <= traj.steps).sum()), "faults": int(traj.reset.any(dim=0).sum()),
           "mean_x_displacement_m": metrics.x_displacement(traj.x, end).mean().item(),
           "mean_forward_speed_mps": traj.forward_speed[1:].mean().item()}
    if traj.foot_clearance is not None:  # how high the feet swing: a blind climb needs them over the riser
        lift = metrics.foot_lift(traj.foot_clearance, end, start=settled)
        out["foot_lift_m"] = nanmean(lift)
    if traj.feet_contact is not None:  # a walking gait rarely has all four feet down; a robot that gave up does
        out["four_feet_down_share"] = nanmean(metrics.healthy_share(traj.feet_contact.all(dim=2), end, settled))
    if traj.torque_saturated is not None:  # a gait that is short of strength sits at the motors' limits
        out["torque_saturated_share"] = nanmean(metrics.healthy_share(traj.torque_saturated, end, settled))
    if drop is None:
        return out
    alive = end > drop  # no fall or fault up to and including the drop step
    after, walked_after = kept_walking(traj, slice(drop, None))
    walking = alive & walked_after
    # the same test on the seconds before the drop, map on: what the drop takes away, not what the terrain does
    _, walking_before = kept_walking(traj, slice(0, drop + 1))
    before_map, after_map = traj.heightmap_absmax[:drop], traj.heightmap_absmax[drop:]
    fell_after = (fall >= drop) & (fall <= traj.steps)
    out.update({
        "falls_before_drop": int((fall < drop).sum()), "falls_after_drop": int(fell_after.sum()),
        "alive_at_drop": int(alive.sum()),
        "walking_forward_before_drop": walking_before.float().mean().item(),
        "walking_forward_after_drop": walking.sum().item() / max(int(alive.sum()), 1),
        "x_displacement_after_drop_m": (metrics.x_displacement(traj.x[drop:], after["fail_step"])[alive].mean().item()
                                        if alive.any() else 0.0),
        "heightmap_max_abs_before_drop": before_map.max().item() if drop > 0 else None,
        "heightmap_max_abs_after_drop": after_map.max().item(),
    })
    return out


def plot(traj, drop: int | None, robot: int, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = traj.to("cpu")
    t = torch.arange(tr.steps + 1) * tr.dt
    td = t[:-1]
    fig, ax = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    x = tr.x - tr.x[0]
    ax[0].plot(t, x, color="0.8", lw=0.6)
    ax[0].plot(t, x.mean(dim=1), color="k", lw=2, label="mean")
    ax[0].plot(t, x[:, robot], color="C0", lw=1.5, label=f"robot {robot} (video)")
    ax[0].set_ylabel("x displacement (m)")
    ax[1].plot(t, tr.forward_speed.mean(dim=1), color="k", lw=1.5, label="mean forward speed")
    ax[1].plot(t, tr.forward_speed[:, robot], color="C0", lw=0.8, label=f"robot {robot}")
    ax[1].plot(t, tr.command_x.mean(dim=1), color="C2", lw=1.5, label="command")  # red dashed is the drop
    ax[1].set_ylabel("speed (m/s)")
    ax[2].plot(t, tr.roll[:, robot], label=f"roll, robot {robot}")
    ax[2].plot(t, tr.pitch[:, robot], label=f"pitch, robot {robot}")
    for s in (-1, 1):
        ax[2].axhline(s * metrics.TILT_LIMIT, color="C3", ls=":", lw=1)
    ax[2].set_ylabel("rad (fall beyond 1.3)")
    ax[3].plot(td, tr.a_blind_norm.mean(dim=1), label="|a_blind| (mean)")
    ax[3].plot(td, tr.a_percep_norm.mean(dim=1), label="|a_percep| (mean)")
    ax[3].set_ylabel("action norm")
    ax[4].plot(td, tr.familiar.float().mean(dim=1), color="C2", label="share with E <= tau (familiar)")
    ax[4].set_ylabel("gate")
    ax[4].set_ylim(-0.05, 1.05)
    err = ax[4].twinx()
    err.semilogy(td, tr.recon_error.mean(dim=1).clamp(min=1e-8), color="C4", lw=0.8, label="mean E")
    err.set_ylabel("VAE error E", color="C4")
    ax[4].set_xlabel("time (s)")
    for a in ax:
        if drop is not None:
            a.axvline(drop * tr.dt, color="C3", ls="--", lw=1.5, label="height map dropped")
        a.legend(loc="upper left", fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def make_video(env, traj, args, out: Path) -> str:
    """play.mp4, or the reason there is none (no GL, no imageio) as a message."""
    from mbc_rl.render import picture_model, render_frames, write_mp4

    if args.no_video:
        return "skipped (--no-video)"
    width, height = (int(v) for v in args.video_size.lower().split("x"))
    stride = max(1, int(round(1.0 / (args.video_fps * traj.dt))))
    try:
        qpos = traj.qpos.cpu().numpy()
        model = picture_model(env.cfg.sim.xml, env.terrain, qpos)
        frames = render_frames(model, qpos, traj.perception[:, args.video_env].cpu().numpy(), stride, width, height)
        write_mp4(str(out / "play.mp4"), frames, fps=1.0 / (stride * traj.dt))
    except (RuntimeError, ImportError) as error:
        return f"no MP4: {error}"
    return f"wrote {out / 'play.mp4'} ({len(frames)} frames)"


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    controller = controller_from_args(args, "play")
    if args.percep_off_after_drop and not isinstance(controller, MbcController):
        raise SystemExit(f"[play] --percep-off-after-drop switches MBC's perceptive agent off; {controller.source} "
                         "has one policy (fix: drop the flag)")
    drop = args.drop_heightmap_at
    env = make_protocol_env(args.task, args.num_envs, args.device, args.field, args.duration, drop_step=drop,
                            overrides={"seed": args.seed, **controller.env_overrides, **parse_set_args(args.env_set)})
    if abs(env.dt - POLICY_DT) > 1e-9:
        raise SystemExit(f"[play] the env's policy step is {env.dt} s, times were parsed at {POLICY_DT} s")
    print(f"[play] {controller.source}; {args.num_envs} robots on {args.terrain}, {args.duration} steps "
          f"({args.duration * env.dt:.1f} s) on {args.device}; "
          + ("perception stays on" if drop is None else f"height map dropped at step {drop} ({drop * env.dt:.2f} s)")
          + (", perceptive agent off from then on" if args.percep_off_after_drop else ""),
          flush=True)
    viewer = None
    if args.viewer:
        from mbc_rl.render import LiveViewer

        try:
            viewer = LiveViewer(env.mj_model, args.video_env, env.dt)
        except RuntimeError as error:
            raise SystemExit(f"[play] {error}") from None
    try:
        traj = rollout(env, controller, args.duration, drop_step=drop, record_env=args.video_env, on_step=viewer,
                       percep_off_at_drop=args.percep_off_after_drop)
    finally:
        if viewer is not None:
            viewer.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "play.py", *(sys.argv[1:] if argv is None else argv)])
    rise = env.cfg.terrain.step_height[0] if args.terrain in STAIRS else None  # after any --set
    result = {"controller": controller.source, "terrain": args.terrain, "stair_rise_m": rise, "device": args.device,
              "card": card_name(args.device),
              "percep_after_drop": None if drop is None else ("off" if args.percep_off_after_drop else "on"),
              **summary(traj, drop), "command": command}
    field = args.terrain if rise is None else f"{args.terrain} ({rise:.2f} m rise)"
    plot(traj, drop, args.video_env, out / "play.png",
         f"{controller.source}\n{field}, {args.num_envs} robots, x command 1 m/s")
    result["video"] = make_video(env, traj, args, out)
    print(f"[play] {result['video']}", flush=True)
    (out / "play.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2), flush=True)
    print(f"[play] wrote {out / 'play.png'} and {out / 'play.json'}", flush=True)
    return result


if __name__ == "__main__":
    main()
