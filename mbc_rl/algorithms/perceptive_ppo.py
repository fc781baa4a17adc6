"""The perceptive agent's PPO (stage 2): the shared PPO (ppo_base.py) plus the perception-cooperation penalty.

    L_percep = L_surrogate + lambda_v L_value - lambda_e H + lambda_a P,   P = mean_i I_i sum_j mu_ij^2

I_i is read from the stored observations (`gate_key`), written once per sample at collection time by the runner
(mbc_rl/algorithms/perception_gate.py). One Adam over the actor and the critic, a fixed learning rate by default
(table "PPO Parameters in Advanced Perceptual Policy Training").
"""

from __future__ import annotations

import torch

from mbc_rl.algorithms.perception_gate import gated_action_penalty
from mbc_rl.algorithms.ppo_base import Batch, BasePPO
from mbc_rl.obs_layout import GATE
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage


class PerceptivePPO(BasePPO):
    """PPO whose loss adds lambda_a x the gated action penalty P on the actor's mean action."""

    def __init__(self, actor: MLPModel, critic: MLPModel, storage: RolloutStorage, action_penalty_coef: float = 0.01,
                 gate_key: str = GATE, **ppo_kwargs) -> None:
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.action_penalty_coef = action_penalty_coef
        self.gate_key = gate_key

    def extra_losses(self, batch: Batch, mean_actions: torch.Tensor) -> dict:
        gate = batch.observations[self.gate_key]
        return {"action_penalty": (self.action_penalty_coef, gated_action_penalty(mean_actions, gate)),
                "gate_rate": (None, gate.float().mean())}
