"""What moves the stage-1 policy's KL during an update: PPO's own steps, or the velocity estimator's.

The KL-adaptive rate reads, before every minibatch step, the KL between the rollout's action distribution and the
actor's now. The blind actor's input holds v_hat = estimator(history), so an estimator step moves the actor's output
as a PPO step does. This script collects one rollout with a stage-1 checkpoint (its optimizers too: a resumable
model_<k>.pt), then replays the update's minibatches from the same start in three ways and prints the KL each
minibatch sees: PPO and estimator steps interleaved on every minibatch (the update before the estimator got its own
pass), PPO alone (the policy pass of today's update: the estimator waits), the estimator alone (PPO frozen). The
PPO rate is the checkpoint's, or --lr, fixed unless --adaptive.

    python scripts/kl_probe.py --checkpoint runs/go2_mbc/<run>/model_<k>.pt --num-envs 64
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json

import torch

from configs.overrides import parse_set_args
from configs.train import train_cfg
from mbc_rl.algorithms.graphed_update import set_learning_rate
from mbc_rl.algorithms.ppo_base import fit_distribution
from mbc_rl.runners.roa_runner import RoaRunner

VARIANTS = {"interleaved": (True, True), "ppo alone": (True, False), "estimator alone": (False, True)}


def kl_now(alg, batch) -> float:
    """The minibatch's mean KL(rollout distribution || actor now), as the adaptive rate reads it."""
    with torch.no_grad():
        fit_distribution(alg.actor, batch.observations, batch.masks, batch.hidden_states[0])
        return alg.actor.get_kl_divergence(batch.old_distribution_params,
                                           alg.actor.output_distribution_params).mean().item()


def probe(checkpoint: str, num_envs: int, warmup: int, lr: float | None, adaptive: bool, seed: int,
          env_set: list[str], variants: dict[str, tuple[bool, bool]] = VARIANTS) -> dict:
    """KL per minibatch for each variant (name -> (PPO steps on, estimator steps on)), all from the same start."""
    import envs

    torch.manual_seed(seed)
    env = envs.make_env("go2_mbc", num_envs=num_envs, device="cpu", stage=1,
                        **{"seed": seed, "terrain.max_init_level": 9, **parse_set_args(env_set)})
    with contextlib.redirect_stdout(io.StringIO()):
        runner = RoaRunner(env, train_cfg(stage=1).to_rsl_rl_dict(), device="cpu")
        runner.load(checkpoint)
    alg = runner.alg
    runner.train_mode()
    it = runner.current_learning_iteration
    it += alg.is_history_iteration(it)  # a PPO iteration: rollouts on z_priv
    runner.begin_iteration(it)
    obs = runner.env.get_observations().to(runner.device)  # the runner's env adds the a_percep group
    for _ in range(warmup + 1):  # warm-up rollouts spread the episodes; the last one is measured
        alg.storage.clear()
        obs = runner.collect_rollout(obs)
    start = {"actor": copy.deepcopy(alg.actor.state_dict()), "critic": copy.deepcopy(alg.critic.state_dict()),
             "opt": copy.deepcopy(alg.optimizer.state_dict()), "est": copy.deepcopy(alg.estimator_optimizer.state_dict())}
    lr0 = alg.learning_rate if lr is None else lr
    if not adaptive:
        alg.schedule = "fixed"
    out = {"checkpoint": checkpoint, "iteration": it, "num_envs": num_envs, "lr": lr0, "adaptive": adaptive,
           "desired_kl": alg.desired_kl, "variants": {}}
    for name, (ppo_on, est_on) in variants.items():
        alg.actor.load_state_dict(start["actor"]); alg.critic.load_state_dict(start["critic"])
        # copies: load_state_dict keeps a state tensor that already has the parameter's dtype and device, and Adam
        # then steps it in place, so the next variant would start from this one's moments
        alg.optimizer.load_state_dict(copy.deepcopy(start["opt"]))
        alg.estimator_optimizer.load_state_dict(copy.deepcopy(start["est"]))
        alg.learning_rate = lr0
        set_learning_rate(alg.optimizer, lr0)
        torch.manual_seed(seed + 1)  # the same minibatches for every variant
        kls, lrs = [], []
        for batch in alg.mini_batches():
            kls.append(kl_now(alg, batch))
            if ppo_on:
                alg._ppo_step(batch)
            if est_on:
                alg._estimator_step(batch)
            lrs.append(alg.learning_rate)
        out["variants"][name] = {"kl": [round(k, 5) for k in kls], "kl_last": kls[-1],
                                 "over_2x_desired": sum(k > 2 * alg.desired_kl for k in kls), "lr_end": lrs[-1]}
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a resumable stage-1 model_<k>.pt (with its optimizers)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--warmup", type=int, default=3, help="rollouts before the measured one")
    p.add_argument("--lr", type=float, default=None, help="the PPO rate (default: the checkpoint's)")
    p.add_argument("--adaptive", action="store_true", help="let the rate adapt as in training")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, help="write the JSON here too")
    args = p.parse_args(argv)
    result = probe(args.checkpoint, args.num_envs, args.warmup, args.lr, args.adaptive, args.seed, args.env_set)
    for name, v in result["variants"].items():
        print(f"{name:16s} KL per minibatch: {' '.join(f'{k:.4f}' for k in v['kl'])}  "
              f"(> 2 x desired: {v['over_2x_desired']} of {len(v['kl'])})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
