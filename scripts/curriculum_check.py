"""How the terrain curriculum moves a policy's robots: one episode each in the training env, counting the ended
episodes that meet the promotion and demotion rules (envs/terrain.py, TerrainCurriculum), overall and split by the
x command each episode had (forward all along, backward at some time, or standing at some time); and how often the
robots under a walking command are off their heading (and walk so), with their mean progress along it.

    python scripts/curriculum_check.py --checkpoint resources/policies/go2_mbc/stage1.pt --num-envs 64 --steps 1100
    python scripts/curriculum_check.py --type stairs_up --level 4 --steps 1010   # every robot on 0.078 m up stairs

With --level the robots stay on that row (the rules are counted, not applied): where promotions and demotions
balance is where the curriculum settles. The policy acts deterministically unless --noise-std adds Gaussian action
noise: `train` samples the checkpoint's own action std, as the training rollouts that the curriculum judges do.
--percep-scale K multiplies an MBC file's perceptive action (a probe: how much of a row's skill is that agent's).
"""

from __future__ import annotations

import argparse
import json

import torch

import envs
from configs.overrides import parse_set_args
from envs.rotations import wrap_to_pi
from mbc_rl.checkpoint import action_noise_std
from mbc_rl.controller import MbcController, load_controller


def shares(rows: list[dict]) -> dict:
    n = max(len(rows), 1)
    return {"episodes": len(rows), "promoted": round(sum(r["up"] for r in rows) / n, 3),
            "demoted": round(sum(r["down"] for r in rows) / n, 3),
            "ended_before_timeout": round(sum(not r["timeout"] for r in rows) / n, 3),  # falls (or faults)
            "walked_m": round(sum(r["walked"] for r in rows) / n, 3),
            "commanded_m": round(sum(r["commanded"] for r in rows) / n, 2)}


OFF_HEADING = 0.5  # rad of heading error
WALKING = 0.5  # m/s of base-frame forward speed


def heading_counts(env) -> torch.Tensor:
    """This step's [walking-command samples, off the heading, off it while walking, summed progress along it (m/s)]:
    a robot that walks off its heading earns the base-frame tracking reward without going where it is sent."""
    cmd = env.commands[:, 0] > 0.0
    off = cmd & (wrap_to_pi(env.heading_target - env.yaw).abs() > OFF_HEADING)
    walking = off & (env.base_lin_vel[:, 0] > WALKING)
    progress = env.lin_vel_in_heading_frame()[:, 0] * cmd
    return torch.stack([cmd.sum(), off.sum(), walking.sum(), progress.sum()]).float()


def heading_summary(c: torch.Tensor) -> dict:
    n = max(c[0].item(), 1.0)
    return {"off_heading_share": round(c[1].item() / n, 3), "off_heading_walking_share": round(c[2].item() / n, 3),
            "progress_along_heading_mps": round(c[3].item() / n, 3), "off_heading_rad": OFF_HEADING,
            "walking_mps": WALKING}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--stage", type=int, default=1, help="terrain mix of this training stage")
    p.add_argument("--type", default=None, help="only this terrain type (e.g. stairs_up), 4 columns of it")
    p.add_argument("--level", type=int, default=None, help="hold every robot on this row (0 = easiest)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=1100, help="policy steps (1000 = one 20 s episode)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override, e.g. --set 'commands.lin_vel_x=(-0.5,1.2)' (repeatable)")
    p.add_argument("--noise-std", default=None, metavar="train|STD",
                   help="Gaussian action noise: 'train' = the checkpoint's own std (as in training rollouts)")
    p.add_argument("--percep-scale", type=float, default=1.0, metavar="K",
                   help="a probe: the perceptive agent's action times K, as the robot applies it and the blind agent "
                        "sees it (1: as trained, 0: the blind agent alone)")
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)  # the action noise repeats with the seed
    overrides = {"seed": args.seed, **parse_set_args(args.env_set)}
    if args.type:
        overrides.update({"terrain.mix": {args.type: 1.0}, "terrain.num_cols": 4})
    env = envs.make_env("go2_mbc", args.num_envs, args.device, stage=args.stage, **overrides)
    ctl = load_controller(args.checkpoint, args.device, "go2_mbc")
    if args.percep_scale != 1.0 and not isinstance(ctl, MbcController):
        raise SystemExit(f"--percep-scale needs an MBC checkpoint (two agents); {args.checkpoint} is one policy")
    try:
        noise_std = action_noise_std(args.noise_std, args.checkpoint, args.device)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    cur, half_tile = env.curriculum, env.terrain.cfg.tile_size / 2
    if args.level is not None:
        if not 0 <= args.level < cur.num_rows:
            raise SystemExit(f"--level must be in [0, {cur.num_rows})")
        cur.levels[:] = args.level
        env.reset_idx(torch.arange(env.num_envs, device=env.device))  # respawn there (the rule counts, not moves)
    level_before = cur.mean_level().item()
    ended = []
    cmd_lo, cmd_hi = env.commands[:, 0].clone(), env.commands[:, 0].clone()  # x command range of each episode
    update = cur.update_masked

    def counting_update(mask, walked, commanded):
        up = walked > half_tile
        down = (walked < 0.5 * commanded) & ~up
        for i in mask.nonzero().flatten().tolist():
            ended.append({"walked": walked[i].item(), "commanded": commanded[i].item(), "up": bool(up[i]),
                          "down": bool(down[i]), "timeout": bool(env.time_out_buf[i]),
                          "cmd_lo": cmd_lo[i].item(), "cmd_hi": cmd_hi[i].item()})
        if args.level is not None:
            return cur.origins(cur.levels, cur.cols)
        return update(mask, walked, commanded)

    cur.update_masked = counting_update
    obs = env.get_observations()
    ctl.begin(env.num_envs)
    ctl.percep_scale = args.percep_scale
    heading = torch.zeros(4, device=env.device)  # walking-command samples: all, off heading, off and walking, progress
    for _ in range(args.steps):
        out = ctl.act(obs)
        actions = out.actions if noise_std is None else out.actions + noise_std * torch.randn_like(out.actions)
        obs, _, dones, _ = env.step(actions)
        ctl.reset_envs(dones)
        heading += heading_counts(env)
        x, new = env.commands[:, 0], dones.bool()
        cmd_lo = torch.where(new, x, torch.minimum(cmd_lo, x))
        cmd_hi = torch.where(new, x, torch.maximum(cmd_hi, x))
    print(json.dumps({
        "type": args.type or "mix", "level": args.level, "noise_std": args.noise_std, "percep_scale": args.percep_scale,
        "step_height_m": list(env.terrain.cfg.step_height),
        "all": shares(ended),
        "forward": shares([e for e in ended if e["cmd_lo"] > 0.0]),
        "backward_at_some_time": shares([e for e in ended if e["cmd_lo"] < 0.0]),
        "standing_at_some_time": shares([e for e in ended if e["cmd_lo"] == 0.0 or e["cmd_hi"] == 0.0]),
        "mean_level_before": level_before, "mean_level_after": cur.mean_level().item(),
        "heading": heading_summary(heading),
    }, indent=2))


if __name__ == "__main__":
    main()
