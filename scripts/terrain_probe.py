"""What the blind actor could know of the ground: supervised probes that read the terrain around the feet from what
the actor sees (o_t alone), from what its history encoder sees (the 10-frame proprio history) and from a longer
history (every 2nd frame of the last `--long-history`), over rollouts of a checkpoint in the training env. A target a
history reads much better than o_t is information the actor's latent z could carry only if the privileged e_t it
imitates held it (the stage-1 issue's audit, item 5).

    python scripts/terrain_probe.py --checkpoint resources/policies/go2_mbc/stage1.pt --type stairs_up --num-envs 256

Targets per foot (FL, FR, RL, RR), in metres: the ground `AHEAD` m ahead of the foot along the base heading minus
the ground under it (a riser in front of the foot), and the ground under the foot relative to the ground under the
base (which step each foot stands on). Probes, on standardized inputs: ridge regression (L2 weight picked on the
validation robots) and an MLP [256, 128] ELU (early-stopped on them); fitted on the robots of the first 80 % of env
indices (the last eighth of those for validation), scored as R^2 per target on the other 20 %.
"""

from __future__ import annotations

import argparse
import json

import torch
import torch.nn as nn

import envs
from configs.overrides import parse_set_args
from mbc_rl.controller import load_controller

AHEAD = (0.05, 0.10, 0.20)  # m ahead of each foot along the base heading


def targets(env) -> dict[str, torch.Tensor]:
    """[N, 4 * len(AHEAD)] rise ahead of each foot and [N, 4] each foot's ground relative to the base's ground."""
    heights = env.heightmap_sensor.sampler.heights
    feet = env.foot_positions()[..., :2]  # [N, 4, 2]
    heading = torch.stack([torch.cos(env.yaw), torch.sin(env.yaw)], dim=1)[:, None, None, :]
    d = torch.tensor(AHEAD, device=env.device)[None, None, :, None]
    under = heights(feet)  # [N, 4]
    ahead = heights(feet[:, :, None, :] + d * heading) - under[..., None]  # [N, 4, K]
    return {"rise_ahead": ahead.flatten(1), "foot_ground_vs_base": under - heights(env.base_pos[:, None, :2])[:, 0:1]}


def r2(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per column: 1 - residual variance / variance (0 = the mean's guess)."""
    return 1.0 - ((pred - y) ** 2).mean(0) / y.var(0, unbiased=False).clamp_min(1e-8)


def split_rows(train: torch.Tensor, env_of_row: torch.Tensor, share: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The `train` rows split by robot into fit and validation rows (the last `share` of the training robots)."""
    robots = env_of_row[train].unique()
    cut = robots[int(len(robots) * (1.0 - share))]
    return train & (env_of_row < cut), train & (env_of_row >= cut)


def standardize(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    return (x - x[rows].mean(0)) / x[rows].std(0).clamp_min(1e-6)


def ridge_probe(x, y, fit, val, test) -> dict:
    """Linear least squares with the L2 weight of the best validation R^2 (then refitted on fit + validation rows)."""
    xs = torch.cat([standardize(x, fit | val), torch.ones(len(x), 1)], dim=1).double()
    yd = y.double()

    def solve(rows, lam):
        a = xs[rows].T @ xs[rows] + lam * rows.sum() * torch.eye(xs.shape[1], dtype=torch.float64)
        return torch.linalg.solve(a, xs[rows].T @ yd[rows])

    lams = [1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0]
    best = max(lams, key=lambda lam: r2(xs[val] @ solve(fit, lam), yd[val]).mean().item())
    w = solve(fit | val, best)
    return {"test": r2(xs[test] @ w, yd[test]).float(), "train": r2(xs[fit | val] @ w, yd[fit | val]).float(),
            "l2": best}


def mlp_probe(x, y, fit, val, test, steps: int, seed: int) -> dict:
    """MLP [256, 128] ELU; the weights of the best validation loss (checked every 100 steps) are scored."""
    torch.manual_seed(seed)
    xs = standardize(x, fit | val)
    ym, ys = y[fit].mean(0), y[fit].std(0).clamp_min(1e-6)
    yn = (y - ym) / ys
    net = nn.Sequential(nn.Linear(x.shape[1], 256), nn.ELU(), nn.Linear(256, 128), nn.ELU(), nn.Linear(128, y.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    idx, best, best_state = fit.nonzero().flatten(), float("inf"), None
    for step in range(steps):
        b = idx[torch.randint(len(idx), (1024,))]
        loss = ((net(xs[b]) - yn[b]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 100 == 99:
            with torch.no_grad():
                v = ((net(xs[val]) - yn[val]) ** 2).mean().item()
            if v < best:
                best, best_state = v, {k: t.clone() for k, t in net.state_dict().items()}
    net.load_state_dict(best_state)
    with torch.no_grad():
        pred = net(xs) * ys + ym
    return {"test": r2(pred[test], y[test]), "train": r2(pred[fit], y[fit])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--type", default="stairs_up", help="terrain type, 4 columns of it, every row (curriculum off)")
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--steps", type=int, default=400, help="policy steps recorded per robot")
    p.add_argument("--skip", type=int, default=50, help="first steps not recorded (the histories fill)")
    p.add_argument("--probe-steps", type=int, default=3000)
    p.add_argument("--long-history", type=int, default=50,
                   help="frames of a longer history built from the recorded o_t (every 2nd frame; 0: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    if args.steps <= args.skip:
        raise SystemExit(f"--steps ({args.steps}) must exceed --skip ({args.skip})")
    torch.manual_seed(args.seed)
    overrides = {"seed": args.seed, "terrain.mix": {args.type: 1.0}, "terrain.num_cols": 4,
                 "terrain.curriculum": False, **parse_set_args(args.env_set)}
    env = envs.make_env("go2_mbc", args.num_envs, args.device, stage=1, **overrides)
    ctl = load_controller(args.checkpoint, args.device, "go2_mbc")
    obs = env.get_observations()
    ctl.begin(env.num_envs)
    rows: dict[str, list[torch.Tensor]] = {"proprio": [], "history": [], "rise_ahead": [], "foot_ground_vs_base": []}
    alive, frames = [], []  # frames: every step's o_t, for the longer history
    with torch.no_grad():
        for t in range(args.steps):
            out = ctl.act(obs)
            frames.append(obs["proprio"].clone())
            if t >= args.skip:
                rows["proprio"].append(obs["proprio"].clone())
                rows["history"].append(obs["proprio_history"].clone())
                for k, v in targets(env).items():
                    rows[k].append(v.clone())
                # a fresh reset's history is the reset frame repeated: only robots whose histories are their own
                alive.append(env.episode_length_buf > max(10, args.long_history))
            obs, _, dones, _ = env.step(out.actions)
            ctl.reset_envs(dones)
    keep = torch.stack(alive)  # [T, N]
    env_of_row = torch.arange(env.num_envs, device=env.device).expand_as(keep)[keep]
    data = {k: torch.stack(v)[keep] for k, v in rows.items()}
    inputs = [("o_t", data["proprio"]), ("history", data["history"])]
    if args.long_history:
        if args.skip < args.long_history:
            raise SystemExit(f"--skip ({args.skip}) must be >= --long-history ({args.long_history})")
        seq = torch.stack(frames)  # [T, N, 45]
        steps = torch.arange(args.skip, args.steps, device=env.device)
        lags = torch.arange(args.long_history - 2, -1, -2, device=env.device)  # oldest first, the newest = o_t
        long = seq[steps[:, None] - lags[None, :]]  # [T', K, N, 45]
        inputs.append((f"history_{args.long_history}", long.permute(0, 2, 1, 3).flatten(2)[keep]))
    train = env_of_row < int(0.8 * env.num_envs)
    fit, val = split_rows(train, env_of_row, 0.125)
    result = {"checkpoint": args.checkpoint, "type": args.type, "num_envs": args.num_envs, "samples": int(keep.sum()),
              "ahead_m": list(AHEAD), "r2": {}}
    for name, x in inputs:
        for target in ("rise_ahead", "foot_ground_vs_base"):
            y = data[target]
            for probe, scores in (("ridge", ridge_probe(x, y, fit, val, ~train)),
                                  ("mlp", mlp_probe(x, y, fit, val, ~train, args.probe_steps, args.seed))):
                per = scores["test"].view(4, -1)
                result["r2"].setdefault(probe, {}).setdefault(name, {})[target] = {
                    "test": round(scores["test"].mean().item(), 3), "train": round(scores["train"].mean().item(), 3),
                    "per_foot": [[round(v, 3) for v in row] for row in per.tolist()],
                    "target_std_m": round(y.std().item(), 4)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
