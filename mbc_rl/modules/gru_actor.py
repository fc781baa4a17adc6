"""MLith's actor (Agarwal et al. 2023, as the MBC paper's "Comparison" describes it: "a GRU neural network as the
Actor, with proprioceptive and exteroceptive inputs fed directly into the GRU"): rsl-rl's `RNNModel` (GRU) on
[o_t, h_t], trained by RecurrentPPO on rsl-rl's recurrent storage. Its export carries the GRU's hidden state in MBC's
controller contract: `last_state` in, `state` out, [N, layers x hidden], zeros at an episode start."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import Deployable, MethodDeployPolicy
from mbc_rl.obs_layout import HEIGHTMAP, HISTORY, PROPRIO
from rsl_rl.models import RNNModel


class GruDeployPolicy(MethodDeployPolicy):
    """(proprio, _, heightmap, hidden) -> (mean action, next hidden); one GRU step for every robot."""

    def __init__(self, actor: GruActor) -> None:
        gru = actor.rnn.rnn
        super().__init__(actor, actor.deploy_dims, state_dim=gru.num_layers * gru.hidden_size)
        self.gru = copy.deepcopy(gru).cpu()
        self.num_layers, self.hidden_size = gru.num_layers, gru.hidden_size

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor,
                last_state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.obs_normalizer(torch.cat([proprio, heightmap], dim=-1))
        hidden = last_state.reshape(-1, self.num_layers, self.hidden_size).transpose(0, 1).contiguous()
        out, hidden = self.gru(x.unsqueeze(0), hidden)
        actions = self.deterministic_output(self.mlp(out.squeeze(0)))
        return actions, hidden.transpose(0, 1).reshape(-1, self.num_layers * self.hidden_size)


class GruActor(Deployable, RNNModel):
    """rsl-rl's GRU model on exactly [proprio, heightmap] (the export's order); Deployable's exporters replace
    rsl-rl's batch-1 GRU export (a hidden-state buffer) with the batched, stateless one above."""

    DEPLOY = GruDeployPolicy
    ROLES = [PROPRIO, HEIGHTMAP]

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 rnn_type: str = "gru", **model_kwargs) -> None:  # RNNModel's hidden_dims, rnn_hidden_dim, ...
        if list(obs_groups[obs_set]) != self.ROLES:
            raise ValueError(f"obs_groups['{obs_set}'] must be exactly {self.ROLES} (the export's input order), "
                             f"got {obs_groups[obs_set]}")
        if rnn_type != "gru":
            raise ValueError(f"GruActor is MLith's GRU, got rnn_type {rnn_type!r} (fix: rnn_type='gru')")
        super().__init__(obs, obs_groups, obs_set, output_dim, rnn_type="gru", **model_kwargs)
        self.deploy_dims = [obs[k].shape[-1] for k in (PROPRIO, HISTORY, HEIGHTMAP)]
