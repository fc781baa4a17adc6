"""The deployable MBC controller: the blind and the perceptive actor in the stage-2 order, from a stage-2 checkpoint.

Per control step (docs/DESIGN.md, "Stage 2: MAPPO and the perception gate"):

    a_blind  = blind(o_t, proprio_history, a_percep_{t-1})     history encoder + estimator, no privileged input
    a_percep = percep(o_t, h_t, a_blind)                       h_t = zeros when the lidar is off
    a_t      = a_blind + a_percep

Both are mean actions. `MbcDeployPolicy` is stateless (a_percep_{t-1} in, a_percep out; TorchScript / ONNX);
`MbcPolicy` wraps it for TensorDict observations and keeps a_percep_{t-1} per env (`reset(dones)` zeroes it).
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn
from tensordict import TensorDict

from mbc_rl.checkpoint import load_checkpoint
from mbc_rl.modules.perceptive_actor import PerceptiveActor, PerceptiveDeployPolicy
from mbc_rl.modules.roa_actor import RoaActor, RoaDeployPolicy
from rsl_rl.utils import resolve_class

MULTI_AGENT_FORMAT = "mbc-multi-agent-v1"  # stage-2 checkpoints (mbc_rl/runners/multi_agent_runner.py)


class MbcDeployPolicy(nn.Module):
    """(proprio, proprio_history, heightmap, last_a_percep) -> (actions, a_percep)."""

    is_recurrent: bool = False

    def __init__(self, blind_actor: RoaActor, percep_actor: PerceptiveActor) -> None:
        super().__init__()
        self.blind = RoaDeployPolicy(blind_actor)
        self.percep = PerceptiveDeployPolicy(percep_actor)

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor,
                last_a_percep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a_blind = self.blind(proprio, proprio_history, last_a_percep)
        a_percep = self.percep(proprio, heightmap, a_blind)
        return a_blind + a_percep, a_percep

    @torch.jit.export
    def reset(self) -> None:
        """Stateless: the caller holds last_a_percep (zero it at an episode start)."""

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        proprio, history, _ = self.blind.get_dummy_inputs()
        _, heightmap, _ = self.percep.get_dummy_inputs()
        return proprio, history, heightmap, torch.zeros(1, self.blind.percep_action_dim)

    @property
    def input_names(self) -> list[str]:
        return ["proprio", "proprio_history", "heightmap", "last_a_percep"]

    @property
    def output_names(self) -> list[str]:
        return ["actions", "a_percep"]


class MbcPolicy(nn.Module):
    """Play / eval: `actions = policy(obs)` on env TensorDicts, `policy.reset(dones)` after every env step."""

    def __init__(self, deploy: MbcDeployPolicy, num_envs: int, device: str | torch.device = "cpu") -> None:
        super().__init__()
        self.deploy = deploy.to(device).eval()
        self.register_buffer("last_a_percep", torch.zeros(num_envs, deploy.blind.percep_action_dim, device=device))
        self.last_a_blind = torch.zeros_like(self.last_a_percep)

    @torch.no_grad()
    def forward(self, obs: TensorDict) -> torch.Tensor:
        actions, a_percep = self.deploy(obs["proprio"], obs["proprio_history"], obs["heightmap"], self.last_a_percep)
        self.last_a_blind = actions - a_percep  # each agent's share, for plots
        self.last_a_percep = a_percep
        return actions

    def reset(self, dones: torch.Tensor | None = None) -> None:
        """Zero a_percep_{t-1} of the envs that were reset (all envs when `dones` is None)."""
        if dones is None:
            self.last_a_percep = torch.zeros_like(self.last_a_percep)
        else:
            self.last_a_percep = torch.where(dones.view(-1, 1).bool(), 0.0, self.last_a_percep)


def load_mbc_policy(path: str | os.PathLike, device: str | torch.device = "cpu") -> MbcDeployPolicy:
    """Rebuild both actors from a stage-2 checkpoint (no env needed) as the stateless deploy controller."""
    state = load_checkpoint(path, map_location=device)
    if state.get("format") != MULTI_AGENT_FORMAT:
        raise ValueError(f"{path} is not a stage-2 checkpoint ({MULTI_AGENT_FORMAT}); format {state.get('format')!r}")
    cfg = state["train_cfg"]
    obs = TensorDict({k: torch.zeros(1, *shape, device=device) for k, shape in state["obs_shapes"].items()},
                     batch_size=[1], device=device)
    actors = []
    for agent_cfg, weights in ((cfg, state["blind"]), (cfg["percep"], state["percep"])):
        actor_class, actor_cfg = resolve_class(agent_cfg["actor"])
        actor = actor_class(obs, agent_cfg["obs_groups"], "actor", state["num_actions"], **actor_cfg).to(device)
        actor.load_state_dict(weights["actor_state_dict"])
        actors.append(actor.eval())
    return MbcDeployPolicy(*actors).to(device).eval()
