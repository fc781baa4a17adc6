"""What the reward pays a controller's robots per second, term by term, while they move and while they stall.

One rollout in the play/eval env (1 m/s forward, mbc_rl/rollout.py); every step's reward state is scored by the
env's own reward settings and by each --variant (reward overrides), and each sample from 1 s on is counted as
stalled (forward speed under 0.1 m/s) or moving, up to the step where training would have ended the robot's
episode (tilt past 1.3 rad or a base contact: the play env itself never ends one, so a fallen robot would pay the
collision term for ever). `moving - stalled` is what the reward pays a robot for walking on instead of standing at a
riser (DESIGN.md, "Foot lift"). `total` is the reward as training pays it (clipped at 0 per step under
`only_positive_rewards`), `terms` are unclipped; a fall's price is not in the rates: `fall_cost` is what one costs
(termination weight x dt) and `ended` counts them.

    python scripts/reward_rates.py --terrain stairs --variant rewards.tracking_sigma=0.125 \\
        --variant rewards.scales.action_rate=-0.03
"""

from __future__ import annotations

import argparse
import copy
import json

import torch

from configs.env import TerminationCfg
from configs.overrides import apply_overrides, parse_set_args
from envs.rewards import RewardManager
from mbc_rl import metrics
from mbc_rl.controller import load_controller
from mbc_rl.rollout import make_protocol_env, play_terrain, rollout

STALL_SPEED = 0.1  # m/s: under a 1 m/s command, slower than this is standing (or stepping in place)
# terms whose state the env keeps only when it weighs them
TRACKED = {"feet_air_time": "air_time", "feet_clearance": "foot_clearance", "feet_edge": "feet_at_edge"}


def variant_rewards(env, variant: str) -> RewardManager:
    cfg = apply_overrides(copy.deepcopy(env.cfg), parse_set_args(variant.split()))
    for term, state in TRACKED.items():
        if getattr(cfg.rewards.scales, term) != 0.0 and getattr(env.cfg.rewards.scales, term) == 0.0:
            raise SystemExit(f"variant {variant!r} weighs {term}, whose {state} the env only keeps when it weighs it "
                             f"too (fix: --set rewards.scales.{term}=<weight>)")
    if cfg.rewards.tracking_frame == "heading" and env.cfg.rewards.tracking_frame != "heading":
        raise SystemExit(f"variant {variant!r} tracks in the heading frame, whose velocity the env only computes when "
                         "it does too (fix: --set rewards.tracking_frame=heading, and a variant "
                         "rewards.tracking_frame=base for the other side)")
    return RewardManager(cfg.rewards, env.dt, env.num_envs, env.device)


def reward_rates(env, controller, steps: int, variants: list[str], settle_steps: int) -> dict:
    """Per variant ("env" first), {stalled, moving}: total and per-term reward per second, and the sample counts."""
    managers = {"env": env.rewards, **{v: variant_rewards(env, v) for v in variants}}
    sums = {v: {k: torch.zeros(len(m.scales), device=env.device) for k in ("stalled", "moving")}
            for v, m in managers.items()}
    totals = {v: {k: torch.zeros((), device=env.device) for k in ("stalled", "moving")} for v in managers}
    counts = {"stalled": torch.zeros((), device=env.device), "moving": torch.zeros((), device=env.device)}
    ended = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    rule, step = TerminationCfg(), {"t": 0}  # training's failure rule
    own_compute = env.rewards.compute

    def scored(s):  # wraps the env's own call: every variant scores the very state the env rewards
        step["t"] += 1
        ended.logical_or_(env.fell(rule))
        if step["t"] > settle_steps:
            stalled = (s.base_lin_vel[:, 0] < STALL_SPEED) & ~ended
            masks = {"stalled": stalled.float(), "moving": (~stalled & ~ended).float()}
            for v, m in managers.items():
                terms = m.terms(s)
                living = m.total(terms * (~s.terminated).float()[:, None])  # the fall's price is apart: fall_cost
                for k, w in masks.items():
                    sums[v][k] += (terms * w[:, None]).sum(dim=0)
                    totals[v][k] += (living * w).sum()
            for k, w in masks.items():
                counts[k] += w.sum()
        return own_compute(s)

    env.rewards.compute = scored
    try:
        rollout(env, controller, steps)
    finally:
        env.rewards.compute = own_compute
    out = {"samples": {k: int(c.item()) for k, c in counts.items()}, "ended": int(ended.sum()),
           "stall_speed_mps": STALL_SPEED, "variants": {}}
    for v, m in managers.items():
        rates = {}
        for k in ("stalled", "moving"):
            per_s = sums[v][k] / (counts[k].clamp(min=1.0) * env.dt)
            total = totals[v][k] / (counts[k].clamp(min=1.0) * env.dt)
            rates[k] = {"total": round(total.item(), 4),
                        "terms": {n: round(per_s[i].item(), 4) for i, n in enumerate(m.scales)}}
        rates["moving_minus_stalled"] = round(rates["moving"]["total"] - rates["stalled"]["total"], 4)
        rates["fall_cost"] = round(m.scales.get("termination", 0.0), 4)
        rates["only_positive_rewards"] = m.cfg.only_positive_rewards
        out["variants"][v] = rates
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--terrain", default="stairs", help="a play.py terrain (stairs = the protocols' 0.13 m up)")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=500, help="policy steps (50 per second)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--variant", action="append", default=[], metavar="'KEY=VALUE ...'",
                   help="reward overrides scored beside the env's own, e.g. rewards.tracking_sigma=0.125 (repeatable)")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override for the rollout itself (repeatable)")
    args = p.parse_args()
    torch.set_num_threads(1)
    env = make_protocol_env("go2_mbc", args.num_envs, args.device, play_terrain(args.terrain), args.steps,
                            overrides=parse_set_args(args.env_set))
    settle = min(metrics.window_steps(env.dt, 1.0), args.steps)  # from 1 s on, past the spawn's fall onto its feet
    out = reward_rates(env, load_controller(args.checkpoint, args.device), args.steps, args.variant, settle)
    print(json.dumps({"checkpoint": args.checkpoint, "terrain": args.terrain, "robots": args.num_envs,
                      "steps": args.steps, **out}, indent=2))


if __name__ == "__main__":
    main()
