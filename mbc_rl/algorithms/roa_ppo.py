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
- Every iteration: the velocity estimator regresses v_t = privileged[:, :3] (MSE) with its own Adam (lr 1e-4), in a
  pass of its own after PPO's: v_hat is an actor input, so PPO's KL and ratios then see the policy's change only.
Multi-GPU (torchrun, mbc_rl/distributed.py): each of the three optimizers steps on gradients averaged over the ranks,
and a KL-adaptive rate is rank 0's, from the KL averaged over the ranks (rsl-rl PPO's rule).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from mbc_rl.algorithms.graphed_update import portable_state, run_step
from mbc_rl.algorithms.ppo_base import Batch, BasePPO, run_update
from mbc_rl.modules.roa_actor import RoaActor
from mbc_rl.optim import make_optimizer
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


class RoaPPO(BasePPO):
    """PPO whose actor is a `RoaActor`; adds the ROA regularizer, history-encoder and estimator updates."""

    actor: RoaActor
    critic: MLPModel

    def __init__(
        self,
        actor: RoaActor,
        critic: MLPModel,
        storage: RolloutStorage,
        action_penalty_coef: float = 0.0,
        action_penalty_reduction: str = "mean",
        history_encoder_interval: int = 20,
        roa_reg_coef_start: float = 0.0,
        roa_reg_coef_end: float = 0.1,
        roa_reg_ramp_start: int = 2000,
        roa_reg_ramp_iterations: int = 3000,
        history_encoder_learning_rate: float = 1e-3,
        estimator_learning_rate: float = 1e-4,
        **ppo_kwargs,
    ) -> None:
        if not isinstance(actor, RoaActor):
            raise TypeError(f"RoaPPO needs a RoaActor, got {type(actor).__name__}")
        super().__init__(actor, critic, storage, **ppo_kwargs)  # PPO's Adam: backbone, priv encoder, std, critic
        # the estimator and the history encoder have their own losses and optimizers
        self.history_encoder_optimizer = make_optimizer("adam", actor.history_encoder.parameters(),
                                                        history_encoder_learning_rate)
        self.estimator_optimizer = make_optimizer("adam", actor.estimator.parameters(), estimator_learning_rate)
        self.action_penalty_coef = action_penalty_coef
        self.action_penalty_reduction = action_penalty_reduction
        self.history_encoder_interval = history_encoder_interval
        self.roa_reg_schedule = (roa_reg_ramp_start, roa_reg_ramp_iterations, roa_reg_coef_start, roa_reg_coef_end)
        self._roa_reg_coef = torch.zeros((), device=self.device)  # a tensor: a captured loss reads its new value
        self.begin_iteration(0)

    def ppo_actor_parameters(self) -> list[nn.Parameter]:
        return self.actor.policy_parameters()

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

    def iteration_scalars(self) -> dict[str, float]:
        return {"ROA/reg_coef": self.roa_reg_coef, "ROA/history_iteration": float(self.history_iteration)}

    # --- rollout -----------------------------------------------------------------------------------------------
    def act(self, obs):
        if self.history_iteration:
            with self._raw_actor.use_history_latent():
                return super().act(obs)
        return super().act(obs)

    # --- update ------------------------------------------------------------------------------------------------
    def minibatch_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        """PPO's step, or on history iterations the history encoder's, each with its own Adam."""
        if self.history_iteration:
            return run_step(self.graphed, "history_encoder", self._history_encoder_step, batch,
                            self.history_encoder_optimizer)
        return run_step(self.graphed, "ppo", self._ppo_step, batch, self.optimizer)

    def estimator_minibatch_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        return {"estimator": run_step(self.graphed, "estimator", self._estimator_step, batch, self.estimator_optimizer)}

    def update(self) -> dict[str, float]:
        # The estimator's pass comes after the policy's: v_hat is an actor input, so an estimator step inside PPO's
        # epochs moves the action distribution, and the KL-adaptive rate (and PPO's ratios) would count that drift
        # as the policy's own change (scripts/kl_probe.py: it alone reached KL 0.015 of the 0.02 that halves the rate)
        return run_update(self, self.minibatch_step, self.estimator_minibatch_step)

    def extra_losses(self, batch: Batch, mean_actions: torch.Tensor) -> dict:
        obs = batch.observations
        with torch.no_grad():
            z_hist = self.actor.history_latent(obs)
        roa = roa_regularizer(self.actor.priv_latent(obs), z_hist)
        penalty = action_penalty(mean_actions, self.action_penalty_reduction)
        return {"roa_reg": (self._roa_reg_coef, roa), "action_penalty": (self.action_penalty_coef, penalty)}

    def history_encoder_losses(self, batch: Batch) -> torch.Tensor:
        obs = batch.observations
        with torch.no_grad():
            z_priv = self.actor.priv_latent(obs)
        return history_encoder_loss(z_priv, self.actor.history_latent(obs))

    def _history_encoder_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        loss = self.history_encoder_losses(batch)
        return {"history_encoder": self._own_step(loss, self.history_encoder_optimizer, self.actor.history_encoder)}

    def estimator_losses(self, batch: Batch) -> torch.Tensor:
        obs = batch.observations
        return estimator_loss(self.actor.estimate_velocity(obs), self.actor.true_velocity(obs))

    def _estimator_step(self, batch: Batch) -> torch.Tensor:
        return self._own_step(self.estimator_losses(batch), self.estimator_optimizer, self.actor.estimator)

    def _own_step(self, loss: torch.Tensor, optimizer: torch.optim.Optimizer, module: nn.Module) -> torch.Tensor:
        """One step of a module trained by its own loss and Adam (the history encoder, the estimator)."""
        optimizer.zero_grad()
        loss.backward()
        self.average_gradients(module.parameters())
        nn.utils.clip_grad_norm_(module.parameters(), self.max_grad_norm)
        optimizer.step()
        return loss.detach()

    # --- checkpoint --------------------------------------------------------------------------------------------
    def save(self) -> dict:
        return portable_state({**super().save(),
                               "history_encoder_optimizer_state_dict": self.history_encoder_optimizer.state_dict(),
                               "estimator_optimizer_state_dict": self.estimator_optimizer.state_dict()})

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if load_cfg is None or load_cfg.get("optimizer"):
            self.history_encoder_optimizer.load_state_dict(loaded_dict["history_encoder_optimizer_state_dict"])
            self.estimator_optimizer.load_state_dict(loaded_dict["estimator_optimizer_state_dict"])
        return load_iteration
