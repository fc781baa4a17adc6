"""RMA's actor (Kumar et al. 2021), as the MBC paper's "Comparison" uses it: "an Adaptation Module to estimate all
privileged observations, but directly inputting the elevation map into proprioception". ROA's actor (roa_actor.py)
with the height map joined to o_t:

    mu = mlp([o_t, h_t, v_hat, z, a_percep])     z = priv_encoder(e_t) in phase 1, history_encoder(history) in phase 2

v_hat (the estimator) and z_hist (the adaptation module, `history_encoder`) together estimate all of `privileged`
from the proprio history. There is no perceptive agent: a_percep is the env wrapper's zeros (kept so the ROA
machinery applies unchanged). Phase 1 and phase 2 are RoaPPO schedules (configs/methods.py); the export is the
phase-2 path, with MBC's controller contract.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import MethodDeployPolicy
from mbc_rl.modules.roa_actor import RoaActor
from mbc_rl.obs_layout import HEIGHTMAP, HISTORY, PROPRIO


class RmaDeployPolicy(MethodDeployPolicy):
    """(proprio, proprio_history, heightmap, _) -> mean action, with the adaptation module's z (no privileged input)."""

    def __init__(self, actor: RmaActor) -> None:
        super().__init__(actor, actor.deploy_dims)
        self.estimator = copy.deepcopy(actor.estimator)
        self.history_encoder = copy.deepcopy(actor.history_encoder)
        self.percep_action_dim = actor.percep_action_dim

    def act(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor) -> torch.Tensor:
        o_t = self.obs_normalizer(torch.cat([proprio, heightmap], dim=-1))
        no_percep = torch.zeros(proprio.shape[0], self.percep_action_dim, device=proprio.device, dtype=proprio.dtype)
        latent = torch.cat([o_t, self.estimator(proprio_history), self.history_encoder(proprio_history), no_percep],
                           dim=-1)
        return self.deterministic_output(self.mlp(latent))


class RmaActor(RoaActor):
    """RoaActor whose o_t is [proprio, heightmap]; the groups must also list `heightmap`."""

    DEPLOY = RmaDeployPolicy

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 heightmap_key: str = HEIGHTMAP, **roa_kwargs) -> None:
        if roa_kwargs.get("obs_normalization"):  # one normalizer would span the map and the history frames
            raise ValueError("RmaActor has no observation normalizer (fix: obs_normalization=False)")
        self.heightmap_key = heightmap_key
        super().__init__(obs, obs_groups, obs_set, output_dim, **roa_kwargs)
        self.deploy_dims = [obs[k].shape[-1] for k in (PROPRIO, HISTORY, HEIGHTMAP)]

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        super()._get_obs_dim(obs, obs_groups, obs_set)  # the ROA roles and their widths
        if self.heightmap_key not in obs_groups[obs_set]:
            raise ValueError(f"obs_groups['{obs_set}'] must list '{self.heightmap_key}' (RMA's map input)")
        self.heightmap_dim = obs[self.heightmap_key].shape[-1]
        return [self.proprio_key, self.heightmap_key], self.proprio_dim + self.heightmap_dim

    def _get_latent_dim(self) -> int:
        return super()._get_latent_dim() + self.heightmap_dim
