"""Where and how a gait stops on the protocol's up stairs (one straight flight, 0.31 m treads): after `--steps`
policy steps under the protocol's 1 m/s command, the tread each foot stands over, each front foot's distance to the
next riser face, and, over the second half of the run, how often each foot is in contact and how often a contact
presses a riser face (|F_xy| > 4 |F_z|, the env's stumble rule). The policy acts deterministically unless
--noise-std adds Gaussian action noise (`train`: a stage-1 checkpoint's own std, as its training rollouts act).

    python scripts/riser_stall.py --checkpoint resources/policies/go2_mbc/stage1.pt --num-envs 32
"""

from __future__ import annotations

import argparse
import json
from typing import Callable

import torch

from envs.heightmap import rise_ahead
from mbc_rl.checkpoint import action_noise_std
from mbc_rl.controller import load_controller
from mbc_rl.rollout import STAIR_RISE, make_protocol_env, play_terrain

LOOK = 1.0  # m ahead of a foot searched for the next riser


def riser_gap(heights: Callable[[torch.Tensor], torch.Tensor], feet_xy: torch.Tensor, rise: float,
              step: float = 0.005) -> torch.Tensor:
    """[...] distance (m) along +x from each foot centre to the first point whose ground is rise / 2 higher than the
    ground under the foot (NaN: none within LOOK)."""
    return rise_ahead(heights, feet_xy, rise / 2, LOOK, step)


def tread_index(heights: Callable[[torch.Tensor], torch.Tensor], feet_xy: torch.Tensor, ground0: torch.Tensor,
                rise: float) -> torch.Tensor:
    """[N, 4] how many risers above the start each foot's ground is."""
    return torch.round((heights(feet_xy) - ground0[:, None]) / rise)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--rise", type=float, default=STAIR_RISE)
    p.add_argument("--device", default="cpu")
    p.add_argument("--noise-std", default=None, metavar="train|STD", help="Gaussian action noise (default: none)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.steps < 2:
        raise SystemExit("--steps must be >= 2 (the contact shares are over the second half)")
    try:  # bad input fails before the env is built
        noise_std = action_noise_std(args.noise_std, args.checkpoint, args.device)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    env = make_protocol_env("go2_mbc", args.num_envs, args.device, play_terrain("stairs", args.rise), args.steps)
    ctl = load_controller(args.checkpoint, args.device, "go2_mbc")
    obs = env.get_observations()
    ctl.begin(env.num_envs)
    heights = env.heightmap_sensor.sampler.heights
    ground0, x0 = heights(env.base_pos[:, None, :2])[:, 0].clone(), env.base_pos[:, 0].clone()
    n = env.num_envs
    contact, press = torch.zeros(n, 4, device=env.device), torch.zeros(n, 4, device=env.device)
    tilted = torch.zeros(n, dtype=torch.bool, device=env.device)
    with torch.no_grad():
        for t in range(args.steps):
            out = ctl.act(obs)
            actions = out.actions if noise_std is None else out.actions + noise_std * torch.randn_like(out.actions)
            obs, _, dones, _ = env.step(actions)
            ctl.reset_envs(dones)
            tilted |= dones.bool() | (env.roll.abs() > 1.0) | (env.pitch.abs() > 1.0)
            if t >= args.steps // 2:
                f = env.foot_forces
                on = f.norm(dim=-1) > 1.0
                contact += on.float()
                press += (on & (f[..., :2].norm(dim=-1) > 4.0 * f[..., 2].abs())).float()
    ok = ~tilted
    feet = env.foot_positions()[..., :2]
    tread = tread_index(heights, feet, ground0, args.rise)[ok]
    gap = riser_gap(heights, feet[:, :2], args.rise)[ok]
    steps_late = args.steps - args.steps // 2
    print(json.dumps({
        "checkpoint": args.checkpoint, "noise_std": args.noise_std, "rise_m": args.rise, "robots": n, "steps": args.steps,
        "fell_or_tilted": int(tilted.sum()), "x_displacement_m": round((env.base_pos[ok, 0] - x0[ok]).mean().item(), 3),
        "all_feet_on_the_start_tread": int((tread.abs().max(dim=1).values == 0).sum()),
        "mean_tread_FL_FR_RL_RR": [round(v, 2) for v in tread.mean(0).tolist()],
        "front_foot_to_riser_m_median_FL_FR": [round(v, 3) for v in gap.nanmedian(0).values.tolist()],
        "foot_radius_m": round(env.foot_radius[0].item(), 3),
        "contact_share_FL_FR_RL_RR": [round(v, 3) for v in (contact[ok].sum(0) / (steps_late * ok.sum())).tolist()],
        "riser_press_share_of_contacts_FL_FR_RL_RR": [
            round(v, 3) for v in (press[ok].sum(0) / contact[ok].sum(0).clamp_min(1.0)).tolist()],
    }, indent=2))


if __name__ == "__main__":
    main()
