"""ROA-PPO: rsl-rl PPO plus the Regularized Online Adaptation terms, for the blind agent (both stages).

Per iteration `it` (set by the runner through `begin_iteration`):
- PPO iterations (it % history_encoder_interval != 0): rollouts act on (v_hat, z_priv). The loss is
      L = surrogate + c_v * value - c_e * entropy + lambda_roa(it) * ||z_priv - sg(z_hist)||_2 + c_a * P
  with P = mean_i sum_j mu_ij^2 on the actor's mean action (the paper's action-penalty form) and lambda_roa a
  linear ramp. One Adam (the PPO one) holds the backbone, priv encoder, std and critic.
- History-encoder iterations (it % history_encoder_interval == 0, "Using history encoder frequency 20"): rollouts
  act on (v_hat, z_hist); only the history encoder is updated, toward sg(z_priv), with its own Adam. PPO does not
  update on this data: it was collected by the z_hist policy, so PPO's importance ratios against z_priv would be
  off-policy (Deep-Whole-Body-Control's choice; extreme-parkour also runs PPO then).
- Every iteration: the velocity estimator regresses v_t = privileged[:, :3] (MSE) with its own Adam (lr 1e-4).
Multi-GPU (torchrun, mbc_rl/distributed.py): each of the three optimizers steps on gradients averaged over the ranks,
and a KL-adaptive rate is rank 0's, from the KL averaged over the ranks (rsl-rl PPO's rule).
"""

from __future__ import annotations

from itertools import chain
from typing import Callable

import torch
import torch.nn as nn

from mbc_rl.algorithms.graphed_update import GraphedUpdate, portable_state, run_step, set_learning_rate
from mbc_rl.distributed import all_reduce_mean, average_gradients, broadcast_float
from mbc_rl.modules.roa_actor import RoaActor
from mbc_rl.optim import make_optimizer
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage


def roa_regularizer(z_priv: torch.Tensor, z_hist: torch.Tensor) -> torch.Tensor:
    """Pulls z_priv toward the history encoder's estimate: mean_i ||z_priv_i - sg(z_hist_i)||_2."""
    return (z_priv - z_hist.detach()).norm(p=2, dim=-1).mean()


def history_encoder_loss(z_priv: torch.Tensor, z_hist: torch.Tensor) -> torch.Tensor:
    """Pulls z_hist toward the privileged latent: mean_i ||sg(z_priv_i) - z_hist_i||_2."""
    return (z_priv.detach() - z_hist).norm(p=2, dim=-1).mean()


def estimator_loss(v_hat: torch.Tensor, v_true: torch.Tensor) -> torch.Tensor:
    """Velocity regression: mean over samples and axes of (v_hat - v_t)^2."""
    return (v_hat - v_true).pow(2).mean()


def action_penalty(mean_actions: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """The stage-1 action penalty: mean_i mean_j mu_ij^2 ("mean") or the paper's P form mean_i sum_j mu_ij^2 ("sum")."""
    if reduction not in ("mean", "sum"):
        raise ValueError(f"action_penalty_reduction must be 'mean' or 'sum', got {reduction!r}")
    per_sample = mean_actions.pow(2).mean(dim=-1) if reduction == "mean" else mean_actions.pow(2).sum(dim=-1)
    return per_sample.mean()


def linear_ramp(it: int, start_it: int, num_its: int, start_value: float, end_value: float) -> float:
    """start_value until start_it, then linear to end_value over num_its iterations, then end_value."""
    fraction = 1.0 if num_its <= 0 else min(max((it - start_it) / num_its, 0.0), 1.0)
    return start_value + fraction * (end_value - start_value)


def fit_distribution(actor: torch.nn.Module, obs) -> None:
    """The actor's action distribution at `obs`, as `actor(obs, stochastic_output=True)` leaves it, without the
    sample it draws: the update never uses it, and a CUDA graph cannot capture that draw (H100, session 6)."""
    actor.distribution.update(actor.mlp(actor.get_latent(obs)))


def ppo_terms(alg: PPO, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
    """rsl-rl PPO's minibatch terms for any `alg` (shared by both stages' agents): clipped surrogate, (clipped) value
    loss, entropy, and the actor's mean action (for action penalties). Adapts a KL-adaptive learning rate first
    (under a CUDA graph, on the device: a graph cannot read the KL on the host)."""
    obs = batch.observations
    fit_distribution(alg.actor, obs)
    log_prob = alg.actor.get_output_log_prob(batch.actions)
    values = alg.critic(obs)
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


def adapt_learning_rate(alg: PPO, kl: torch.Tensor) -> None:
    """rsl-rl's KL-adaptive rule on a minibatch's mean KL: /1.5 above 2 x desired KL, x1.5 below desired KL / 2,
    within [1e-5, 1e-2]. On several ranks (rsl-rl's multi-GPU rule): the KL is averaged over the ranks, rank 0 sets
    the rate, all take it."""
    kl_mean = (all_reduce_mean(kl) if alg.is_multi_gpu else kl).item()
    if alg.gpu_global_rank == 0:
        if kl_mean > alg.desired_kl * 2.0:
            alg.learning_rate = max(1e-5, alg.learning_rate / 1.5)
        elif 0.0 < kl_mean < alg.desired_kl / 2.0:
            alg.learning_rate = min(1e-2, alg.learning_rate * 1.5)
    if alg.is_multi_gpu:
        alg.learning_rate = broadcast_float(alg.learning_rate, alg.device)
    set_learning_rate(alg.optimizer, alg.learning_rate)


def adapt_learning_rate_on_device(alg: PPO, kl: torch.Tensor) -> None:
    """The same rule on the optimizer's device-tensor rate (`make_capturable`), with no host read: what a CUDA graph
    can hold. `alg.learning_rate` (logs) is read back once per update, in run_update."""
    with torch.no_grad():
        for group in alg.optimizer.param_groups:
            lr = group["lr"]
            lower, higher = (lr / 1.5).clamp(min=1e-5), (lr * 1.5).clamp(max=1e-2)
            lr.copy_(torch.where(kl > alg.desired_kl * 2.0, lower,
                                 torch.where((kl > 0.0) & (kl < alg.desired_kl / 2.0), higher, lr)))


def run_update(alg: PPO, step: Callable[[RolloutStorage.Batch], dict[str, torch.Tensor]]) -> dict[str, float]:
    """rsl-rl PPO's update frame for both stages' agents: `step` on every minibatch of every epoch, then the
    observation normalizers on the rollout and a cleared storage; returns each loss averaged over the minibatches
    (one host read per loss, at the end)."""
    sums: dict[str, torch.Tensor] = {}
    num_updates = 0
    graphed: GraphedUpdate | None = getattr(alg, "graphed", None)
    for batch in alg.storage.mini_batch_generator(alg.num_mini_batches, alg.num_learning_epochs):
        for key, value in step(batch if graphed is None else graphed.load(batch)).items():
            sums[key] = sums.get(key, 0.0) + value.detach()
        num_updates += 1
    if graphed is not None and alg.schedule == "adaptive":
        alg.learning_rate = float(alg.optimizer.param_groups[0]["lr"])  # the device-tensor rate, for the logs
    obs = alg.storage.observations.flatten(0, 1)
    alg.actor.update_normalization(obs)
    alg.critic.update_normalization(obs)
    alg.storage.clear()
    return {key: (value / num_updates).item() for key, value in sums.items()}


class RoaPPO(PPO):
    """PPO whose actor is a `RoaActor`; adds the ROA regularizer, history-encoder and estimator updates."""

    actor: RoaActor
    critic: MLPModel

    def __init__(
        self,
        actor: RoaActor,
        critic: MLPModel,
        storage: RolloutStorage,
        action_penalty_coef: float = 0.1,
        action_penalty_reduction: str = "mean",
        history_encoder_interval: int = 20,
        roa_reg_coef_start: float = 0.0,
        roa_reg_coef_end: float = 0.1,
        roa_reg_ramp_start: int = 2000,
        roa_reg_ramp_iterations: int = 3000,
        history_encoder_learning_rate: float = 1e-3,
        estimator_learning_rate: float = 1e-4,
        optimizer: str = "adam",
        learning_rate: float = 1e-3,
        multi_gpu_cfg: dict | None = None,
        rnd_cfg: dict | None = None,
        symmetry_cfg: dict | None = None,
        **ppo_kwargs,
    ) -> None:
        if not isinstance(actor, RoaActor):
            raise TypeError(f"RoaPPO needs a RoaActor, got {type(actor).__name__}")
        # The ROA update loop below has no RND/symmetry terms: refuse rather than ignore
        if rnd_cfg or symmetry_cfg:
            raise ValueError("RoaPPO supports neither RND nor symmetry augmentation")
        super().__init__(actor, critic, storage, optimizer=optimizer, learning_rate=learning_rate,
                         multi_gpu_cfg=multi_gpu_cfg, **ppo_kwargs)
        # PPO's Adam must not hold the estimator or history encoder: they have their own losses and optimizers
        self.optimizer = make_optimizer(optimizer, chain(actor.policy_parameters(), critic.parameters()), learning_rate)
        self.history_encoder_optimizer = make_optimizer("adam", actor.history_encoder.parameters(),
                                                        history_encoder_learning_rate)
        self.estimator_optimizer = make_optimizer("adam", actor.estimator.parameters(), estimator_learning_rate)
        self.action_penalty_coef = action_penalty_coef
        self.action_penalty_reduction = action_penalty_reduction
        self.history_encoder_interval = history_encoder_interval
        self.roa_reg_schedule = (roa_reg_ramp_start, roa_reg_ramp_iterations, roa_reg_coef_start, roa_reg_coef_end)
        self._roa_reg_coef = torch.zeros((), device=self.device)  # a tensor: a captured loss reads its new value
        self.graphed: GraphedUpdate | None = None
        self.begin_iteration(0)

    # --- schedule ----------------------------------------------------------------------------------------------
    def is_history_iteration(self, it: int) -> bool:
        return self.history_encoder_interval > 0 and it % self.history_encoder_interval == 0

    def begin_iteration(self, it: int) -> None:
        """Set this iteration's rollout latent (z_priv or z_hist) and ROA coefficient."""
        self.iteration = it
        self.history_iteration = self.is_history_iteration(it)
        start, length, v0, v1 = self.roa_reg_schedule
        self.roa_reg_coef = linear_ramp(it, start, length, v0, v1)
        self._roa_reg_coef.fill_(self.roa_reg_coef)

    # --- rollout -----------------------------------------------------------------------------------------------
    def act(self, obs):
        if self.history_iteration:
            with self._raw_actor.use_history_latent():
                return super().act(obs)
        return super().act(obs)

    # --- update ------------------------------------------------------------------------------------------------
    def update(self) -> dict[str, float]:
        def step(batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
            g = self.graphed
            if self.history_iteration:
                losses = run_step(g, "history_encoder", self._history_encoder_step, batch,
                                  self.history_encoder_optimizer)
            else:
                losses = run_step(g, "ppo", self._ppo_step, batch, self.optimizer)
            estimator = run_step(g, "estimator", self._estimator_step, batch, self.estimator_optimizer)
            return {**losses, "estimator": estimator}

        return run_update(self, step)

    def ppo_losses(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        """Every term of the PPO-iteration loss on one minibatch, with `total` (adapts the KL learning rate)."""
        obs = batch.observations
        terms = ppo_terms(self, batch)
        surrogate, value, entropy, mean_actions = (terms[k] for k in ("surrogate", "value", "entropy", "mean_actions"))

        with torch.no_grad():
            z_hist = self.actor.history_latent(obs)
        roa = roa_regularizer(self.actor.priv_latent(obs), z_hist)
        penalty = action_penalty(mean_actions, self.action_penalty_reduction)
        total = (surrogate + self.value_loss_coef * value - self.entropy_coef * entropy
                 + self._roa_reg_coef * roa + self.action_penalty_coef * penalty)
        return {"total": total, "surrogate": surrogate, "value": value, "entropy": entropy, "roa_reg": roa,
                "action_penalty": penalty}

    def _ppo_step(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        losses = self.ppo_losses(batch)
        self.optimizer.zero_grad()
        losses.pop("total").backward()
        self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.policy_parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        return {key: value.detach() for key, value in losses.items()}

    def history_encoder_losses(self, batch: RolloutStorage.Batch) -> torch.Tensor:
        obs = batch.observations
        with torch.no_grad():
            z_priv = self.actor.priv_latent(obs)
        return history_encoder_loss(z_priv, self.actor.history_latent(obs))

    def _history_encoder_step(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        loss = self.history_encoder_losses(batch)
        self.history_encoder_optimizer.zero_grad()
        loss.backward()
        self.average_gradients(self.actor.history_encoder.parameters())
        nn.utils.clip_grad_norm_(self.actor.history_encoder.parameters(), self.max_grad_norm)
        self.history_encoder_optimizer.step()
        return {"history_encoder": loss.detach()}

    def estimator_losses(self, batch: RolloutStorage.Batch) -> torch.Tensor:
        obs = batch.observations
        return estimator_loss(self.actor.estimate_velocity(obs), self.actor.true_velocity(obs))

    def _estimator_step(self, batch: RolloutStorage.Batch) -> torch.Tensor:
        loss = self.estimator_losses(batch)
        self.estimator_optimizer.zero_grad()
        loss.backward()
        self.average_gradients(self.actor.estimator.parameters())
        nn.utils.clip_grad_norm_(self.actor.estimator.parameters(), self.max_grad_norm)
        self.estimator_optimizer.step()
        return loss.detach()

    # --- multi-GPU -------------------------------------------------------------------------------------------------
    def average_gradients(self, params) -> None:
        """Average these parameters' gradients over the ranks (a no-op on one process)."""
        if self.is_multi_gpu:
            average_gradients(params, self.gpu_world_size, self.grad_reduce_bucket_mb)

    def reduce_parameters(self) -> None:
        # Only what PPO's Adam steps: the estimator and history encoder keep stale gradients of their own steps
        self.average_gradients(chain(self.actor.policy_parameters(), self.critic.parameters()))

    # --- checkpoint --------------------------------------------------------------------------------------------
    def save(self) -> dict:
        saved = super().save()
        saved["history_encoder_optimizer_state_dict"] = self.history_encoder_optimizer.state_dict()
        saved["estimator_optimizer_state_dict"] = self.estimator_optimizer.state_dict()
        return portable_state(saved)

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if load_cfg is None or load_cfg.get("optimizer"):
            self.history_encoder_optimizer.load_state_dict(loaded_dict["history_encoder_optimizer_state_dict"])
            self.estimator_optimizer.load_state_dict(loaded_dict["estimator_optimizer_state_dict"])
        return load_iteration
