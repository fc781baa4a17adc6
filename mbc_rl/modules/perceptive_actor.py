"""The perceptive agent's actor (stage 2): s_percep = [o_t, h_t, a_blind] -> a_percep (MBC paper, "Action Space &
State Space"; table "Network Architecture", Perceptive Policy: [512, 256, 128]).

rsl-rl's `MLPModel` on three observation groups in a fixed order (proprio, heightmap, the blind agent's action of
this step), plus two choices of ours:
- the mean head's last layer starts at zero, so a_percep = 0 at the first stage-2 step and the summed controller is
  exactly the pretrained blind one; the perceptive agent grows its share from there;
- the export (`as_jit` / `as_onnx`) takes the three inputs by name, for the two-agent controller
  (mbc_rl/modules/mbc_policy.py).
The critic is rsl-rl's stock `MLPModel` on the global state.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import Deployable, DeployPolicy
from mbc_rl.obs_layout import BLIND_ACTION, BLIND_ACTION_NOW, HEIGHTMAP, PERCEP_ACTION, PROPRIO
from rsl_rl.models import MLPModel


class PerceptiveDeployPolicy(DeployPolicy):
    """(proprio, heightmap, a_blind) -> mean perceptive action. A height map of zeros is a valid input (lidar off)."""

    INPUTS = (PROPRIO, HEIGHTMAP, BLIND_ACTION)
    OUTPUTS = (PERCEP_ACTION,)

    def __init__(self, actor: PerceptiveActor) -> None:
        super().__init__(actor.input_dims)
        self.copy_actor_head(actor)
        self.proprio_dim, self.heightmap_dim, self.blind_action_dim = actor.input_dims

    def forward(self, proprio: torch.Tensor, heightmap: torch.Tensor, a_blind: torch.Tensor) -> torch.Tensor:
        x = self.obs_normalizer(torch.cat([proprio, heightmap, a_blind], dim=-1))
        return self.deterministic_output(self.mlp(x))


class PerceptiveActor(Deployable, MLPModel):
    """Gaussian policy on [o_t, h_t, a_blind_now]; a zero-initialised mean head (optional)."""

    DEPLOY = PerceptiveDeployPolicy  # what the exporters write

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        proprio_key: str = PROPRIO,
        heightmap_key: str = HEIGHTMAP,
        blind_action_key: str = BLIND_ACTION_NOW,
        zero_init_output: bool = True,
        **model_kwargs,  # rsl-rl MLPModel's activation, obs_normalization, distribution_cfg
    ) -> None:
        roles = [proprio_key, heightmap_key, blind_action_key]
        if list(obs_groups[obs_set]) != roles:
            raise ValueError(f"obs_groups['{obs_set}'] must be exactly {roles} (the export's input order), "
                             f"got {obs_groups[obs_set]}")
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, **model_kwargs)
        self.proprio_key, self.heightmap_key, self.blind_action_key = roles
        self.input_dims = [obs[k].shape[-1] for k in roles]
        if zero_init_output:
            last = [m for m in self.mlp.modules() if isinstance(m, nn.Linear)][-1]
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    @torch.no_grad()
    def deploy_forward(self, obs: TensorDict) -> torch.Tensor:
        """Mean action from an observation TensorDict (evaluation, play)."""
        return self(obs)
