"""The perceptive agent's PPO (stage 2): rsl-rl PPO plus the perception-cooperation penalty.

    L_percep = L_surrogate + lambda_v L_value - lambda_e H + lambda_a P,   P = mean_i I_i sum_j mu_ij^2

The PPO terms are the ones the blind agent uses (`ppo_terms` in roa_ppo.py, rsl-rl's formulas); rollout, storage,
returns and checkpoints are rsl-rl's PPO unchanged. I_i is read from the stored observations (`gate_key`), written
once per sample at collection time by the runner (mbc_rl/algorithms/perception_gate.py). One Adam over the actor and
the critic, a fixed learning rate by default (table "PPO Parameters in Advanced Perceptual Policy Training").
Multi-GPU: gradients averaged over the ranks before each step (rsl-rl's `reduce_parameters`), the KL rule as ROA-PPO's.
"""

from __future__ import annotations

from itertools import chain

import torch
import torch.nn as nn

from mbc_rl.algorithms.graphed_update import GraphedUpdate, portable_state, run_step
from mbc_rl.algorithms.perception_gate import gated_action_penalty
from mbc_rl.algorithms.roa_ppo import ppo_terms, run_update
from mbc_rl.optim import make_optimizer
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage

GATE_KEY = "percep_gate"  # I_i per sample, in the perceptive agent's observations


class PerceptivePPO(PPO):
    """PPO whose loss adds lambda_a x the gated action penalty P on the actor's mean action."""

    def __init__(
        self,
        actor: MLPModel,
        critic: MLPModel,
        storage: RolloutStorage,
        action_penalty_coef: float = 0.01,
        gate_key: str = GATE_KEY,
        multi_gpu_cfg: dict | None = None,
        rnd_cfg: dict | None = None,
        symmetry_cfg: dict | None = None,
        **ppo_kwargs,
    ) -> None:
        # The update loop below has no RND/symmetry terms: refuse rather than ignore
        if rnd_cfg or symmetry_cfg:
            raise ValueError("PerceptivePPO supports neither RND nor symmetry augmentation")
        super().__init__(actor, critic, storage, multi_gpu_cfg=multi_gpu_cfg, **ppo_kwargs)
        # rsl-rl's optimizer over the same parameters, fused (mbc_rl/optim.py)
        params = chain(actor.parameters(), critic.parameters())
        self.optimizer = make_optimizer(ppo_kwargs.get("optimizer", "adam"), params, self.learning_rate)
        self.action_penalty_coef = action_penalty_coef
        self.gate_key = gate_key
        self.graphed: GraphedUpdate | None = None  # set by the runner for runner.cuda_graph_update

    def ppo_losses(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        """Every term of the loss on one minibatch, with `total`; adapts a KL-adaptive learning rate."""
        terms = ppo_terms(self, batch)
        gate = batch.observations[self.gate_key]
        penalty = gated_action_penalty(terms["mean_actions"], gate)
        total = (terms["surrogate"] + self.value_loss_coef * terms["value"] - self.entropy_coef * terms["entropy"]
                 + self.action_penalty_coef * penalty)
        return {"total": total, "surrogate": terms["surrogate"], "value": terms["value"], "entropy": terms["entropy"],
                "action_penalty": penalty, "gate_rate": gate.float().mean()}

    def _ppo_step(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        losses = self.ppo_losses(batch)
        self.optimizer.zero_grad()
        losses.pop("total").backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        return {key: value.detach() for key, value in losses.items()}

    def save(self) -> dict:
        return portable_state(super().save())

    def update(self) -> dict[str, float]:
        return run_update(self, lambda batch: run_step(self.graphed, "ppo", self._ppo_step, batch, self.optimizer))
