"""Where and how a gait stalls on the protocol's discrete course (boxes up to 0.15 m, 1 m/s, map zero): for every
robot that fails, the failure (stuck or tilt), how far from its spawn, and at the start of its last 2 s, which feet
stand below a face (ground >= --face m higher within --ahead m along +x), how wide that face's box is along x, and
how high each foot rose above the ground below it during those 2 s.
A stall is "front" where a front foot faces a box, "hind" where only hind feet do (the front feet got past its
face), "other" where no foot does. The policy acts deterministically, as in the protocol.

    python scripts/discrete_stall.py --checkpoint resources/policies/go2_mbc/stage1.pt --num-envs 64
"""

from __future__ import annotations

import argparse
import json
from typing import Callable

import torch

from configs.terrain import discrete
from envs.heightmap import ground_along_x, rise_ahead
from mbc_rl import metrics
from mbc_rl.controller import load_controller
from mbc_rl.rollout import make_protocol_env, rollout

Heights = Callable[[torch.Tensor], torch.Tensor]
FRONT, HIND = [0, 1], [2, 3]  # FL FR RL RR (the env's foot order)


def face_ahead(heights: Heights, feet_xy: torch.Tensor, face: float, ahead: float, step: float = 0.01):
    """Per foot [..., 4]: whether ground >= `face` m above the foot's own stands within `ahead` m along +x, the
    distance to it (NaN: none), the width along x of that raised ground (up to 1 m), and the ground under the foot."""
    under = heights(feet_xy)
    dist = rise_ahead(heights, feet_xy, face, ahead, step)
    hit = ~dist.isnan()
    span = torch.arange(0.0, 1.0 + step / 2, step, device=feet_xy.device)
    on_top = ground_along_x(heights, feet_xy, torch.nan_to_num(dist)[..., None] + span) - under[..., None] >= face / 2
    width = torch.where(hit, on_top.int().cumprod(dim=-1).sum(dim=-1) * step, dist)  # up to the first drop
    return hit, dist, width, under


def peak_lift(lift: torch.Tensor, start: torch.Tensor, end: torch.Tensor, robots: torch.Tensor) -> torch.Tensor:
    """[K, 4] each foot's highest gap to the ground below it (lift [T + 1, N, 4]) over steps start..end of robots."""
    t = torch.arange(lift.shape[0], device=lift.device)[:, None]
    inside = (t >= start[None]) & (t <= end[None])  # [T + 1, K]
    return torch.where(inside[..., None], lift[:, robots], float("-inf")).amax(dim=0)


def classify(hit: torch.Tensor) -> list[str]:
    """Per robot [N, 4] feet facing a box -> "front" (a front foot does), "hind" (only hind feet do) or "other"."""
    front, hind = hit[:, FRONT].any(dim=1), hit[:, HIND].any(dim=1)
    return ["front" if f else "hind" if h else "other" for f, h in zip(front.tolist(), hind.tolist())]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--max-height", type=float, default=0.15, help="the course's tallest box (m)")
    p.add_argument("--face", type=float, default=0.05, help="a face is a rise of at least this (m)")
    p.add_argument("--ahead", type=float, default=0.3, help="how far ahead of a foot a face counts (m)")
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    if args.steps < metrics.window_steps(0.02) + 1:
        raise SystemExit(f"--steps must exceed the 2 s stall window ({metrics.window_steps(0.02)} steps)")
    torch.set_num_threads(1)
    env = make_protocol_env("go2_mbc", args.num_envs, args.device, discrete(args.max_height), args.steps, drop_step=0)
    ctl = load_controller(args.checkpoint, args.device, "go2_mbc")
    feet = torch.zeros(args.steps + 1, args.num_envs, 4, 2, device=env.device)
    lift = torch.zeros(args.steps + 1, args.num_envs, 4, device=env.device)  # each foot's gap to the ground below it

    def record(t, e):
        feet[t], lift[t] = e.foot_positions()[..., :2], e.foot_clearance()

    record(0, env)
    with torch.no_grad():
        traj = rollout(env, ctl, args.steps, drop_step=0, on_step=record)
    w = metrics.window_steps(traj.dt)
    fail = metrics.failure_step(traj.roll, traj.pitch, traj.reset, traj.x, w)
    failed = torch.nonzero(fail <= args.steps).flatten()
    stuck = metrics.stuck(traj.x, w)
    half_platform = env.terrain.cfg.platform_size / 2
    robots, counts = [], {}
    t0 = (fail[failed] - w).clamp_min(0)  # the stall window's start
    xy = feet[t0, failed]
    hit, _, width, _ = face_ahead(env.heightmap_sensor.sampler.heights, xy, args.face, args.ahead)
    kinds = classify(hit)
    peak = peak_lift(lift, t0, fail[failed], failed)
    for i, k in enumerate(failed.tolist()):
        f = int(fail[k])
        how = "stuck" if stuck[f, k] else "reset" if traj.reset[f, k] else "tilt"
        from_spawn = float(traj.x[f, k] - traj.origin[k, 0])
        widths = width[i][hit[i]]
        robots.append({"robot": k, "failure": how, "time_s": round(f * traj.dt, 2),
                       "x_from_spawn_m": round(from_spawn, 2), "stall": kinds[i],
                       "feet_facing_FL_FR_RL_RR": "".join(str(v) for v in hit[i].int().tolist()),
                       "face_box_width_m": round(widths.min().item(), 2) if len(widths) else None,
                       "peak_lift_FL_FR_RL_RR_m": [round(v, 3) for v in peak[i].tolist()]})
        key = f"{how}/{kinds[i]}"
        counts[key] = counts.get(key, 0) + 1
    hind_stalls = [i for i, k in enumerate(kinds) if k == "hind"]
    near = [r for r in robots if r["x_from_spawn_m"] < half_platform + 0.6]
    narrow = [r for r in robots if r["face_box_width_m"] is not None and r["face_box_width_m"] < 0.5]
    print(json.dumps({
        "checkpoint": args.checkpoint, "robots": args.num_envs, "steps": args.steps, "max_height_m": args.max_height,
        "success_rate": round(1.0 - len(failed) / args.num_envs, 4), "failures": len(failed),
        "by_failure_and_stall": dict(sorted(counts.items())),
        "hind_stalls_median_peak_lift_m": {  # over each stall window: how high the feet rise in front of the face
            "front": round(peak[hind_stalls][:, FRONT].median().item(), 3) if hind_stalls else None,
            "hind": round(peak[hind_stalls][:, HIND].median().item(), 3) if hind_stalls else None},
        f"within_{half_platform + 0.6:.1f}_m_of_spawn": len(near), "facing_a_box_narrower_than_0.5_m": len(narrow),
        "per_robot": robots,
    }, indent=2))


if __name__ == "__main__":
    main()
