"""The two actors as one stateless deploy module, in the stage-2 order (docs/DESIGN.md, "Stage 2"):

    a_blind  = blind(o_t, proprio_history, a_percep_{t-1})     history encoder + estimator, no privileged input
    a_percep = percep(o_t, h_t, a_blind)                       h_t = zeros when the lidar is off
    a_t      = a_blind + a_percep

Both are mean actions; the caller holds a_percep_{t-1} (mbc_rl/controller.py, zeros at an episode start).
"""

from __future__ import annotations

import os

import torch

from mbc_rl.agent_obs import summed_action
from mbc_rl.checkpoint import MULTI_AGENT_FORMAT, build_actor, load_checkpoint, zero_obs
from mbc_rl.modules.deploy_policy import DeployPolicy
from mbc_rl.modules.perceptive_actor import PerceptiveActor, PerceptiveDeployPolicy
from mbc_rl.modules.roa_actor import RoaActor, RoaDeployPolicy
from mbc_rl.obs_layout import HEIGHTMAP, HISTORY, PERCEP_ACTION, PROPRIO


class MbcDeployPolicy(DeployPolicy):
    """(proprio, proprio_history, heightmap, last_a_percep) -> (actions, a_percep)."""

    INPUTS = (PROPRIO, HISTORY, HEIGHTMAP, "last_a_percep")
    OUTPUTS = ("actions", PERCEP_ACTION)

    def __init__(self, blind_actor: RoaActor, percep_actor: PerceptiveActor) -> None:
        blind, percep = RoaDeployPolicy(blind_actor), PerceptiveDeployPolicy(percep_actor)
        super().__init__([*blind.input_dims[:2], percep.heightmap_dim, blind.percep_action_dim])
        self.blind, self.percep = blind, percep

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor,
                last_a_percep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a_blind = self.blind(proprio, proprio_history, last_a_percep)
        a_percep = self.percep(proprio, heightmap, a_blind)
        return summed_action(a_blind, a_percep), a_percep


def load_mbc_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> MbcDeployPolicy:
    """Rebuild both actors from a stage-2 checkpoint (no env needed) as the stateless deploy module."""
    state = load_checkpoint(path, map_location=device)
    if state.get("format") != MULTI_AGENT_FORMAT:
        raise ValueError(f"{path} is not a stage-2 checkpoint ({MULTI_AGENT_FORMAT}); format {state.get('format')!r}")
    cfg, obs = state["train_cfg"], zero_obs(state["obs_shapes"], device)
    actors = []
    for agent_cfg, weights in ((cfg, state["blind"]), (cfg["percep"], state["percep"])):
        actor = build_actor(agent_cfg, obs, state["num_actions"], device)
        actor.load_state_dict(weights["actor_state_dict"])
        actors.append(actor.eval())
    return MbcDeployPolicy(*actors).to(device).eval()
