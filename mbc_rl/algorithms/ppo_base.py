"""The PPO both agents share: rsl-rl PPO's minibatch terms and update frame, with one Adam over what the subclass
trains, the KL-adaptive rate (on the host, or on the device under a CUDA graph) and a CUDA-graph-able minibatch step.

    L = surrogate + c_v * value - c_e * entropy + sum_k c_k * extra_k

Subclasses add their terms (`extra_losses`): ROA-PPO (roa_ppo.py) the ROA regularizer and the blind action penalty,
PerceptivePPO (perceptive_ppo.py) the gated penalty. Multi-GPU: gradients averaged over the ranks before each step
(rsl-rl's rule); a KL-adaptive rate is rank 0's, from the KL averaged over the ranks.
"""

from __future__ import annotations

from itertools import chain
from typing import Callable

import torch
import torch.nn as nn

from mbc_rl.algorithms.graphed_update import GraphedUpdate, portable_state, run_step, set_learning_rate
from mbc_rl.distributed import all_reduce_mean, average_gradients, broadcast_float
from mbc_rl.optim import make_optimizer
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage

Batch = RolloutStorage.Batch


def fit_distribution(actor: torch.nn.Module, obs, masks: torch.Tensor | None = None, hidden_state=None) -> None:
    """The actor's action distribution at `obs`, as `actor(obs, stochastic_output=True)` leaves it, without the
    sample it draws: the update never uses it, and a CUDA graph cannot capture that draw (H100, session 6).
    `masks` and `hidden_state`: a recurrent actor's padded trajectories (rsl-rl's recurrent minibatches)."""
    actor.distribution.update(actor.mlp(actor.get_latent(obs, masks, hidden_state)))


def ppo_terms(alg: PPO, batch: Batch) -> dict[str, torch.Tensor]:
    """rsl-rl PPO's minibatch terms: clipped surrogate, (clipped) value loss, entropy, and the actor's mean action
    (for action penalties). Adapts a KL-adaptive learning rate first (under a CUDA graph on the device: a graph
    cannot read the KL on the host)."""
    obs = batch.observations
    fit_distribution(alg.actor, obs, batch.masks, batch.hidden_states[0])
    log_prob = alg.actor.get_output_log_prob(batch.actions)
    values = alg.critic(obs, masks=batch.masks, hidden_state=batch.hidden_states[1])
    entropy = alg.actor.output_entropy.mean()
    mean_actions = alg.actor.output_mean
    if alg.desired_kl is not None and alg.schedule == "adaptive":
        with torch.no_grad():
            kl = alg.actor.get_kl_divergence(batch.old_distribution_params, alg.actor.output_distribution_params)
        if getattr(alg, "graphed", None) is None:
            adapt_learning_rate(alg, kl.mean())
        else:
            adapt_learning_rate_on_device(alg, kl.mean())

    ratio = torch.exp(log_prob - torch.squeeze(batch.old_actions_log_prob))
    advantages = torch.squeeze(batch.advantages)
    surrogate = torch.max(-advantages * ratio,
                          -advantages * torch.clamp(ratio, 1.0 - alg.clip_param, 1.0 + alg.clip_param)).mean()
    if alg.use_clipped_value_loss:
        value_clipped = batch.values + (values - batch.values).clamp(-alg.clip_param, alg.clip_param)
        value = torch.max((values - batch.returns).pow(2), (value_clipped - batch.returns).pow(2)).mean()
    else:
        value = (batch.returns - values).pow(2).mean()
    return {"surrogate": surrogate, "value": value, "entropy": entropy, "mean_actions": mean_actions}


LR_MIN, LR_MAX = 1e-5, 1e-2  # rsl-rl's bounds of the KL-adaptive rate


def adapt_learning_rate(alg: PPO, kl: torch.Tensor) -> None:
    """rsl-rl's KL-adaptive rule on a minibatch's mean KL: /1.5 above 2 x desired KL, x1.5 below desired KL / 2,
    within [LR_MIN, LR_MAX]. On several ranks: the KL is averaged over the ranks, rank 0 sets the rate, all take it."""
    kl_mean = (all_reduce_mean(kl) if alg.is_multi_gpu else kl).item()
    if alg.gpu_global_rank == 0:
        if kl_mean > alg.desired_kl * 2.0:
            alg.learning_rate = max(LR_MIN, alg.learning_rate / 1.5)
        elif 0.0 < kl_mean < alg.desired_kl / 2.0:
            alg.learning_rate = min(LR_MAX, alg.learning_rate * 1.5)
    if alg.is_multi_gpu:
        alg.learning_rate = broadcast_float(alg.learning_rate, alg.device)
    set_learning_rate(alg.optimizer, alg.learning_rate)


def adapt_learning_rate_on_device(alg: PPO, kl: torch.Tensor) -> None:
    """The same rule on the optimizer's device-tensor rate (`make_capturable`), with no host read: what a CUDA graph
    can hold. `alg.learning_rate` (logs) is read back once per update."""
    with torch.no_grad():
        for group in alg.optimizer.param_groups:
            lr = group["lr"]
            lower, higher = (lr / 1.5).clamp(min=LR_MIN), (lr * 1.5).clamp(max=LR_MAX)
            lr.copy_(torch.where(kl > alg.desired_kl * 2.0, lower,
                                 torch.where((kl > 0.0) & (kl < alg.desired_kl / 2.0), higher, lr)))


class BasePPO(PPO):
    """rsl-rl PPO with the shared loss, step and update frame; subclasses add loss terms and optimizers."""

    actor: MLPModel
    critic: MLPModel

    def __init__(self, actor: MLPModel, critic: MLPModel, storage: RolloutStorage, optimizer: str = "adam",
                 learning_rate: float = 1e-3, rnd_cfg: dict | None = None, symmetry_cfg: dict | None = None,
                 **ppo_kwargs) -> None:
        if rnd_cfg or symmetry_cfg:  # the update below has no RND/symmetry terms: refuse rather than ignore
            raise ValueError(f"{type(self).__name__} supports neither RND nor symmetry augmentation")
        super().__init__(actor, critic, storage, optimizer=optimizer, learning_rate=learning_rate, **ppo_kwargs)
        # rsl-rl's optimizer, fused (mbc_rl/optim.py), over what PPO trains only
        self.optimizer = make_optimizer(optimizer, chain(self.ppo_actor_parameters(), critic.parameters()),
                                        learning_rate)
        self.graphed: GraphedUpdate | None = None  # set by the runner for runner.cuda_graph_update

    def ppo_actor_parameters(self) -> list[nn.Parameter]:
        """The actor parameters PPO's Adam steps (ROA-PPO leaves out its estimator and history encoder)."""
        return list(self.actor.parameters())

    # --- the runner's hooks ----------------------------------------------------------------------------------------
    def begin_iteration(self, it: int) -> None:
        """Per-iteration schedule, set before the rollout (ROA-PPO: its latent source); plain PPO has none."""

    def iteration_scalars(self) -> dict[str, float]:
        """TensorBoard scalars of the schedule (ROA-PPO: its coefficient and iteration kind)."""
        return {}

    def mini_batches(self):
        """The update's minibatches: shuffled samples (a recurrent PPO: whole trajectories)."""
        return self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)

    # --- loss ------------------------------------------------------------------------------------------------------
    def extra_losses(self, batch: Batch, mean_actions: torch.Tensor) -> dict[str, tuple[torch.Tensor | float | None,
                                                                                       torch.Tensor]]:
        """name -> (coefficient, term) added to the loss; coefficient None: logged only."""
        return {}

    def ppo_losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Every term of the loss on one minibatch, with `total` (adapts a KL-adaptive learning rate)."""
        terms = ppo_terms(self, batch)
        total = terms["surrogate"] + self.value_loss_coef * terms["value"] - self.entropy_coef * terms["entropy"]
        losses = {key: terms[key] for key in ("surrogate", "value", "entropy")}
        for name, (coef, term) in self.extra_losses(batch, terms["mean_actions"]).items():
            if coef is not None:
                total = total + coef * term
            losses[name] = term
        return {"total": total, **losses}

    # --- update ----------------------------------------------------------------------------------------------------
    def _ppo_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        losses = self.ppo_losses(batch)
        self.optimizer.zero_grad()
        losses.pop("total").backward()
        self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.ppo_actor_parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        return {key: value.detach() for key, value in losses.items()}

    def minibatch_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One minibatch's optimizer steps (CUDA-graph replayed under `graphed`)."""
        return run_step(self.graphed, "ppo", self._ppo_step, batch, self.optimizer)

    def update(self) -> dict[str, float]:
        return run_update(self, self.minibatch_step)

    # --- multi-GPU -------------------------------------------------------------------------------------------------
    def average_gradients(self, params) -> None:
        """Average these parameters' gradients over the ranks (a no-op on one process)."""
        if self.is_multi_gpu:
            average_gradients(params, self.gpu_world_size, self.grad_reduce_bucket_mb)

    def reduce_parameters(self) -> None:
        # Only what PPO's Adam steps: other optimizers' parameters keep their own steps' gradients
        self.average_gradients(chain(self.ppo_actor_parameters(), self.critic.parameters()))

    def save(self) -> dict:
        return portable_state(super().save())


def run_update(alg: BasePPO, *passes: Callable[[Batch], dict[str, torch.Tensor]]) -> dict[str, float]:
    """rsl-rl PPO's update frame: each pass runs its step on every minibatch of every epoch, one pass after the other
    (ROA-PPO: the policy's, then the estimator's), then the observation normalizers on the rollout and a cleared
    storage; returns each loss averaged over the minibatches of its pass (one host read per loss)."""
    sums: dict[str, torch.Tensor] = {}
    counts: dict[str, int] = {}
    graphed: GraphedUpdate | None = getattr(alg, "graphed", None)
    for step in passes:
        for batch in alg.mini_batches():
            for key, value in step(batch if graphed is None else graphed.load(batch)).items():
                sums[key] = sums.get(key, 0.0) + value.detach()
                counts[key] = counts.get(key, 0) + 1
    if graphed is not None and alg.schedule == "adaptive":
        alg.learning_rate = float(alg.optimizer.param_groups[0]["lr"])  # the device-tensor rate, for the logs
    obs = alg.storage.observations.flatten(0, 1)
    alg.actor.update_normalization(obs)
    alg.critic.update_normalization(obs)
    alg.storage.clear()
    return {key: (value / counts[key]).item() for key, value in sums.items()}
