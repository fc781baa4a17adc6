"""How the terrain curriculum moves a policy's robots: one episode each in the training env, counting the ended
episodes that meet the promotion and demotion rules (envs/terrain.py, TerrainCurriculum).

    python scripts/curriculum_check.py --checkpoint resources/policies/go2_mbc/stage1.pt --num-envs 64 --steps 1100
"""

from __future__ import annotations

import argparse
import json

import torch

import envs
from mbc_rl.controller import load_controller


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--stage", type=int, default=1, help="terrain mix of this training stage")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=1100, help="policy steps (1000 = one 20 s episode)")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    torch.set_num_threads(1)
    ctl = load_controller(args.checkpoint, args.device, "go2_mbc")
    env = envs.make_env("go2_mbc", args.num_envs, args.device, stage=args.stage, seed=args.seed)
    cur, half_tile = env.curriculum, env.terrain.cfg.tile_size / 2
    ended = []  # (walked, commanded, timed out, promoted, demoted) per ended episode
    update = cur.update_masked

    def counting_update(mask, walked, commanded):
        up = walked > half_tile
        down = (walked < 0.5 * commanded) & ~up
        for row in zip(walked[mask].tolist(), commanded[mask].tolist(), env.time_out_buf[mask].tolist(),
                       up[mask].tolist(), down[mask].tolist()):
            ended.append(row)
        return update(mask, walked, commanded)

    cur.update_masked = counting_update
    level_before = cur.mean_level().item()
    obs = env.get_observations()
    ctl.begin(env.num_envs)
    for _ in range(args.steps):
        out = ctl.act(obs)
        obs, _, dones, _ = env.step(out.actions)
        ctl.reset_envs(dones)
    timeouts = [e for e in ended if e[2]]
    mean = lambda xs: sum(xs) / max(len(xs), 1)  # noqa: E731
    print(json.dumps({
        "episodes_ended": len(ended), "ended_before_timeout": len(ended) - len(timeouts),  # falls (or faults)
        "promoted": sum(e[3] for e in ended), "demoted": sum(e[4] for e in ended),
        "timeout_walked_m": round(mean([e[0] for e in timeouts]), 2),
        "timeout_commanded_m": round(mean([e[1] for e in timeouts]), 2),
        "mean_level_before": level_before, "mean_level_after": cur.mean_level().item(),
    }, indent=2))


if __name__ == "__main__":
    main()
