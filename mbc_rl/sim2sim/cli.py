"""python -m mbc_rl.sim2sim --controller DIR --terrain stairs|stairs_down|discrete|flat|gap|pit|pillars
    --mode on|off|drop [--drop-heightmap-at 5s] --num-robots 16 --duration 20s --out DIR [--format onnx|torchscript]
    [--workers N] [--no-heightmap-noise] [--delay-steps D] [--stair-rise M] [--seed 0]

The exported controller in plain C MuJoCo (mbc_rl/sim2sim/__init__.py). Mode on: the map stays on; off: dark from
the first observation (the perception-failure protocol); drop: dark from --drop-heightmap-at (play.py's drop).
x command 1 m/s, heading +x. Writes sim2sim.json (the protocol's success / MXD / failure causes by mbc_rl.metrics,
and play.py's play.json fields) and sim2sim.png (play.py's figure; no VAE read-out: the export has no VAE).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from mbc_rl.export import read_metadata
from mbc_rl.sim2sim.contract import from_metadata
from mbc_rl.sim2sim.courses import COURSES, build
from mbc_rl.sim2sim.policy import FORMATS
from mbc_rl.sim2sim.worker import Job, run

MODES = ("on", "off", "drop")
XML = str(Path(__file__).resolve().parents[2] / "resources" / "robots" / "go2" / "go2.xml")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from play import parse_time

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--controller", required=True, help="a directory with controller.json and controller.onnx / .pt")
    p.add_argument("--format", default="onnx", choices=FORMATS)
    p.add_argument("--terrain", default="stairs", choices=COURSES)
    p.add_argument("--stair-rise", type=float, default=None, metavar="M", help="riser (m) of the stairs courses")
    p.add_argument("--mode", default="drop", choices=MODES)
    p.add_argument("--drop-heightmap-at", type=parse_time, default=parse_time("5s"), metavar="TIME",
                   help="mode drop: '5s' or a step count")
    p.add_argument("--num-robots", type=int, default=16)
    p.add_argument("--duration", type=parse_time, default=parse_time("20s"), metavar="TIME", help="'20s' or steps")
    p.add_argument("--out", default="out/sim2sim")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: one per core)")
    p.add_argument("--no-heightmap-noise", dest="heightmap_noise", action="store_false",
                   help="a clean map (default: paper Table 4's noise and 10 Hz hold, as in training and the protocols)")
    p.add_argument("--delay-steps", type=int, default=None, help="fixed action delay in physics steps "
                   "(default: drawn per robot in controller.json's range)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.num_robots < 1 or args.workers < 1:
        p.error("--num-robots and --workers must be >= 1")
    if args.mode == "drop" and not 0 <= args.drop_heightmap_at <= args.duration:
        p.error(f"--drop-heightmap-at ({args.drop_heightmap_at} steps) must lie within --duration ({args.duration})")
    return args


def drop_step(args) -> int | None:
    return {"on": None, "off": 0, "drop": args.drop_heightmap_at}[args.mode]


def run_shards(jobs: list[Job], workers: int) -> dict[str, np.ndarray]:
    """Each shard in its own process (the C MuJoCo bindings hold the GIL, threads would not use a second core)."""
    if workers == 1 or len(jobs) == 1:
        parts = [run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(len(jobs), mp_context=get_context("spawn")) as pool:
            parts = list(pool.map(run, jobs))
    return {k: np.concatenate([p[k] for p in parts], axis=-1 if parts[0][k].ndim == 1 else 1) for k in parts[0]}


def trajectory(rec: dict[str, np.ndarray], course, dt: float, command_x: float):
    """mbc_rl.rollout.Trajectory of the merged shards (torch), for mbc_rl.metrics and play.py's summary / plot."""
    import torch

    from mbc_rl.rollout import Trajectory

    t = lambda k: torch.from_numpy(np.ascontiguousarray(rec[k]))  # noqa: E731
    n = rec["x"].shape[1]
    decisions = rec["a_blind_norm"].shape
    origin = torch.tensor([[0.0, course.lane_y(lane), course.spawn_z] for lane in rec["lanes"]])
    return Trajectory(dt=dt, **{k: t(k).float() for k in ("x", "y", "z", "roll", "pitch", "forward_speed",
                                                           "heightmap_absmax", "a_blind_norm", "a_percep_norm")},
                      command_x=torch.full((decisions[0] + 1, n), command_x), collision=t("collision"),
                      reset=t("reset"), perception=t("perception"),
                      recon_error=torch.full(decisions, float("nan")), familiar=torch.zeros(decisions, dtype=torch.bool),
                      origin=origin, feet_contact=t("feet_contact"), torque_saturated=t("torque_saturated"))


def protocol_metrics(traj) -> dict:
    from mbc_rl import metrics

    m = metrics.perception_failure_metrics(traj.x, traj.roll, traj.pitch, traj.reset, traj.dt)
    causes = np.bincount(m["cause"].numpy(), minlength=len(metrics.FAILURE_CAUSES)).tolist()
    return {"success_rate": m["success"].float().mean().item(), "mxd_m": m["x_displacement"].mean().item(),
            "failures": dict(zip(metrics.FAILURE_CAUSES[1:], causes[1:]))}


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    import play
    from mbc_rl.rollout import COMMAND_X, play_terrain

    meta = read_metadata(args.controller)
    contract = from_metadata(meta)
    if abs(contract.policy_dt - play.POLICY_DT) > 1e-9:
        raise SystemExit(f"[sim2sim] controller.json's policy step is {contract.policy_dt} s; times were parsed at "
                         f"{play.POLICY_DT} s")
    field = play_terrain(args.terrain if args.terrain != "flat" else "flat",
                         args.stair_rise if args.terrain in ("stairs", "stairs_down") else None)
    course = build(args.terrain, field, args.num_robots, length=max(24.0, args.duration * contract.policy_dt + 4.0),
                   seed=args.seed)
    drop = drop_step(args)
    lanes = np.array_split(np.arange(args.num_robots), min(args.workers, args.num_robots))
    jobs = [Job(meta, args.controller, args.format, XML, course, [int(i) for i in part], args.duration, drop,
                args.heightmap_noise, args.delay_steps, (COMMAND_X, 0.0, 0.0), args.seed) for part in lanes]
    print(f"[sim2sim] {meta['source']} ({args.format}); {args.num_robots} robots on {args.terrain}, mode {args.mode}, "
          f"{args.duration} steps, {len(jobs)} processes", flush=True)
    start = time.time()
    rec = run_shards(jobs, args.workers)
    wall = time.time() - start
    traj = trajectory(rec, course, contract.policy_dt, COMMAND_X)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "mbc_rl.sim2sim", *(sys.argv[1:] if argv is None else argv)])
    result = {"simulator": f"C MuJoCo {__import__('mujoco').__version__} (CPU)", "controller": meta["source"],
              "controller_dir": str(args.controller), "format": args.format, "terrain": args.terrain,
              "course": course.params, "mode": args.mode, "heightmap_noise": args.heightmap_noise,
              "delay_steps": np.bincount(rec["delay_steps"], minlength=contract.max_delay_steps + 1).tolist(),
              "protocol": protocol_metrics(traj), **play.summary(traj, drop),
              "wall_s": wall, "workers": len(jobs),
              "robot_seconds_per_wall_second": args.num_robots * args.duration * contract.policy_dt / wall,
              "command": command}
    play.plot(traj, drop, 0, out / "sim2sim.png", f"C MuJoCo: {meta['source']}\n{args.terrain}, mode {args.mode}, "
              f"{args.num_robots} robots, x command 1 m/s")
    (out / "sim2sim.json").write_text(json.dumps(result, indent=2, default=float))
    print(json.dumps(result, indent=2, default=float), flush=True)
    print(f"[sim2sim] wrote {out / 'sim2sim.json'} and {out / 'sim2sim.png'}", flush=True)
    return result
