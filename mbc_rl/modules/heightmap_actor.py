"""The Baseline's actor (MBC paper, "Comparison": "Training directly with proprioception and height map"): rsl-rl's
`MLPModel` on [o_t, h_t], no history, no estimator; its export reads the proprio and the height map of MBC's
controller contract (mbc_rl/modules/deploy_policy.py, `MethodDeployPolicy`)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import Deployable, MethodDeployPolicy
from mbc_rl.obs_layout import HEIGHTMAP, HISTORY, PROPRIO
from rsl_rl.models import MLPModel


class HeightmapDeployPolicy(MethodDeployPolicy):
    """(proprio, _, heightmap, _) -> mean action."""

    def __init__(self, actor: HeightmapActor) -> None:
        super().__init__(actor, actor.deploy_dims)

    def act(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor) -> torch.Tensor:
        return self.deterministic_output(self.mlp(self.obs_normalizer(torch.cat([proprio, heightmap], dim=-1))))


class HeightmapActor(Deployable, MLPModel):
    """Gaussian policy on exactly [proprio, heightmap] (the export's order)."""

    DEPLOY = HeightmapDeployPolicy
    ROLES = [PROPRIO, HEIGHTMAP]

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 **model_kwargs) -> None:  # rsl-rl MLPModel's hidden_dims, activation, obs_normalization, distribution
        if list(obs_groups[obs_set]) != self.ROLES:
            raise ValueError(f"obs_groups['{obs_set}'] must be exactly {self.ROLES} (the export's input order), "
                             f"got {obs_groups[obs_set]}")
        super().__init__(obs, obs_groups, obs_set, output_dim, **model_kwargs)
        # the deploy contract's three observation widths (the history is the env's, unused here)
        self.deploy_dims = [obs[k].shape[-1] for k in (PROPRIO, HISTORY, HEIGHTMAP)]

    @torch.no_grad()
    def deploy_forward(self, obs: TensorDict) -> torch.Tensor:
        return self(obs)
