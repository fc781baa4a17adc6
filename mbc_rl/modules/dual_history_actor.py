"""Dual-History's actor (Li et al. 2024, as the MBC paper's "Comparison" describes it: "short-term and long-term
history observation are processed separately"), plus the height map:

    short = the newest `short_frames` proprio frames, flattened (the newest is o_t)    straight into the MLP
    long  = a 1-D CNN over the whole proprio history (`HistoryEncoder`, ROA's)        -> a latent
    mu    = mlp([short, long, h_t])

The env's `proprio_history` is the long history (its length: the method's `obs.history_length`). The CNN is trained
by the PPO loss end to end, as in Li et al.; its export reads the history and the map of MBC's controller contract.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import Deployable, MethodDeployPolicy
from mbc_rl.modules.roa_actor import HistoryEncoder
from mbc_rl.obs_layout import HEIGHTMAP, HISTORY, PROPRIO, PROPRIO_DIM
from rsl_rl.models import MLPModel


def dual_history_latent(history: torch.Tensor, long_latent: torch.Tensor, heightmap: torch.Tensor,
                        short_dim: int) -> torch.Tensor:
    """[short history, long-history latent, height map]: one function for training and the export."""
    return torch.cat([history[:, -short_dim:], long_latent, heightmap], dim=-1)


class DualHistoryDeployPolicy(MethodDeployPolicy):
    """(_, proprio_history, heightmap, _) -> mean action."""

    def __init__(self, actor: DualHistoryActor) -> None:
        super().__init__(actor, actor.deploy_dims)
        self.long_encoder = copy.deepcopy(actor.long_encoder)
        self.short_dim = actor.short_dim

    def act(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor) -> torch.Tensor:
        latent = dual_history_latent(proprio_history, self.long_encoder(proprio_history), heightmap, self.short_dim)
        return self.deterministic_output(self.mlp(latent))


class DualHistoryActor(Deployable, MLPModel):
    """Gaussian policy on [short history, CNN(long history), h_t] from the groups [proprio_history, heightmap]."""

    DEPLOY = DualHistoryDeployPolicy
    ROLES = [HISTORY, HEIGHTMAP]

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 short_frames: int = 4, long_latent_dim: int = 32, long_encoder_cfg: dict | None = None,
                 activation: str = "elu", obs_normalization: bool = False, **model_kwargs) -> None:
        if obs_normalization:  # the env already scales every observation (DESIGN.md); the latent is not one group
            raise ValueError("DualHistoryActor has no observation normalizer (fix: obs_normalization=False)")
        self.short_frames, self.long_latent_dim = short_frames, long_latent_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, activation=activation, **model_kwargs)
        self.long_encoder = HistoryEncoder(PROPRIO_DIM, self.history_length, long_latent_dim, activation=activation,
                                           **(long_encoder_cfg or {}))
        self.deploy_dims = [obs[k].shape[-1] for k in (PROPRIO, HISTORY, HEIGHTMAP)]

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        if list(obs_groups[obs_set]) != self.ROLES:
            raise ValueError(f"obs_groups['{obs_set}'] must be exactly {self.ROLES}, got {obs_groups[obs_set]}")
        history_dim = obs[HISTORY].shape[-1]
        self.history_length = history_dim // PROPRIO_DIM
        if history_dim % PROPRIO_DIM or not 0 < self.short_frames <= self.history_length:
            raise ValueError(f"a history of {history_dim / PROPRIO_DIM:g} frames cannot hold {self.short_frames} "
                             "short frames (fix: a longer obs.history_length or fewer short_frames)")
        self.short_dim = self.short_frames * PROPRIO_DIM
        self.heightmap_dim = obs[HEIGHTMAP].shape[-1]
        return self.ROLES, history_dim + self.heightmap_dim

    def _get_latent_dim(self) -> int:
        return self.short_dim + self.long_latent_dim + self.heightmap_dim

    def get_latent(self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state=None) -> torch.Tensor:
        history = obs[HISTORY]
        return dual_history_latent(history, self.long_encoder(history), obs[HEIGHTMAP], self.short_dim)

    @torch.no_grad()
    def deploy_forward(self, obs: TensorDict) -> torch.Tensor:
        return self(obs)
