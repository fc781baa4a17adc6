"""How hard the stage-1 action penalty pulls against PPO: on one rollout of a stage-1 checkpoint, the gradient of
each loss term with respect to the actor's mean actions and its PPO parameters, per minibatch, with no step taken.

ROA-PPO's loss can add c x mean_i mean_j mu_ij^2 (`ppo.action_penalty_coef`; the stage-1 table's "Action Penalty
Coefficient" is 0.1, ours 0), whose pull always points at the default pose; the probe prices it at --coef (default
the table's). Per joint this prints, averaged over the update's minibatches: the RMS mean action, the penalty's
and the surrogate's mean gradient along sign(mu) (their systematic push toward the default pose, > 0, or away from
it, < 0), and over the PPO parameters the gradient norms of the surrogate (+ entropy term) and of the penalty and the
cosine between them; the surrogate's pull comes with its standard error (from the spread over one epoch's disjoint
minibatches).

    python scripts/penalty_probe.py --checkpoint resources/policies/go2_mbc/stage1.pt --num-envs 1024
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json

import torch

from configs.overrides import parse_set_args
from configs.train import PAPER_BLIND_ACTION_PENALTY, train_cfg
from mbc_rl.algorithms.ppo_base import ppo_terms
from mbc_rl.checkpoint import load_checkpoint
from mbc_rl.runners.roa_runner import RoaRunner

JOINTS = ("hip", "thigh", "calf")


def flat_grad(loss: torch.Tensor, params: list[torch.nn.Parameter]) -> torch.Tensor:
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    return torch.cat([(g if g is not None else torch.zeros_like(p)).flatten() for g, p in zip(grads, params)])


def probe(checkpoint: str, num_envs: int, warmup: int, seed: int, env_set: list[str],
          coef: float = PAPER_BLIND_ACTION_PENALTY) -> dict:
    import envs

    torch.manual_seed(seed)
    env = envs.make_env("go2_mbc", num_envs=num_envs, device="cpu", stage=1,
                        **{"seed": seed, "terrain.max_init_level": 9, **parse_set_args(env_set)})
    with contextlib.redirect_stdout(io.StringIO()):
        runner = RoaRunner(env, train_cfg(stage=1).to_rsl_rl_dict(), device="cpu")
        runner.load_state(load_checkpoint(checkpoint, map_location="cpu"), checkpoint,
                          load_cfg={"actor": True, "critic": True, "vae": True, "iteration": True, "optimizer": False})
    alg = runner.alg
    alg.schedule = "fixed"  # no rate to adapt: nothing is stepped
    runner.train_mode()
    it = runner.current_learning_iteration
    it += alg.is_history_iteration(it)  # a PPO iteration: rollouts on z_priv
    runner.begin_iteration(it)
    obs = runner.env.get_observations().to(runner.device)
    for _ in range(warmup + 1):  # warm-up rollouts spread the episodes; the last one is measured
        alg.storage.clear()
        obs = runner.collect_rollout(obs)
    params = [p for p in alg.ppo_actor_parameters() if p.requires_grad]
    rows = []
    torch.manual_seed(seed + 1)
    for batch in alg.mini_batches():
        terms = ppo_terms(alg, batch)
        mu = terms["mean_actions"]
        policy_loss = terms["surrogate"] - alg.entropy_coef * terms["entropy"]
        penalty = coef * alg.extra_losses(batch, mu)["action_penalty"][1]
        sign = torch.sign(mu.detach())
        g_pol_mu = torch.autograd.grad(policy_loss, mu, retain_graph=True)[0] * len(mu)  # per sample, batch-mean loss
        g_pen_mu = torch.autograd.grad(penalty, mu, retain_graph=True)[0] * len(mu)
        g_pol, g_pen = flat_grad(policy_loss, params), flat_grad(penalty, params)
        rows.append({"rms_mu": mu.detach().pow(2).mean(0).sqrt(),
                     "pen_toward_default": (g_pen_mu * sign).mean(0),  # descent moves mu by -grad: > 0 shrinks |mu|
                     "ppo_toward_default": (g_pol_mu * sign).mean(0),
                     "norm_ppo": g_pol.norm(), "norm_pen": g_pen.norm(),
                     "cos": torch.nn.functional.cosine_similarity(g_pol, g_pen, dim=0)})
    mean = {k: torch.stack([r[k] for r in rows]).mean(0) for k in rows[0]}
    # the epochs reshuffle one rollout: the spread over one epoch's disjoint minibatches / sqrt(their count) is the
    # standard error of the rollout's mean
    per_epoch = alg.num_mini_batches
    spread = {k: torch.stack([r[k] for r in rows[:per_epoch]]).std(0) / per_epoch ** 0.5 for k in rows[0]}

    def per_joint_type(v: torch.Tensor) -> dict:
        return {name: round(v.view(4, 3)[:, j].mean().item(), 5) for j, name in enumerate(JOINTS)}

    return {"checkpoint": checkpoint, "iteration": it, "num_envs": num_envs, "minibatches": len(rows),
            "action_penalty_coef": coef, "rms_mean_action": per_joint_type(mean["rms_mu"]),
            "penalty_pull_toward_default": per_joint_type(mean["pen_toward_default"]),
            "surrogate_pull_toward_default": per_joint_type(mean["ppo_toward_default"]),
            "surrogate_pull_standard_error": per_joint_type(spread["ppo_toward_default"]),
            "grad_norm_surrogate": round(mean["norm_ppo"].item(), 5),
            "grad_norm_penalty": round(mean["norm_pen"].item(), 5), "cosine": round(mean["cos"].item(), 3)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage1.pt")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--warmup", type=int, default=1, help="rollouts before the measured one")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--coef", type=float, default=PAPER_BLIND_ACTION_PENALTY, help="penalty coefficient to price")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(json.dumps(probe(args.checkpoint, args.num_envs, args.warmup, args.seed, args.env_set, args.coef), indent=2))


if __name__ == "__main__":
    main()
