"""The two agents' view of each other (MBC paper, "Action Space & State Space"; docs/DESIGN.md, "Stage 2"): the
cross-observed action groups the runner adds to the env's observations, and the summed action the robot applies.

    blind actor   [o_t, v_hat, z, a_percep]      a_percep = perceptive mean action of t-1
    percep actor  [o_t, h_t, a_blind_now]        a_blind_now = blind mean action of t (sampled first)
    both critics  [o_t, v_t, e_t, h_t, a_percep, a_blind]    a_blind = applied blind action of t-1
    robot         a_t = a_blind + a_percep
Stage 1 has no perceptive agent: a_percep stays zero and a_blind is the applied action.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from mbc_rl.obs_layout import BLIND_ACTION, BLIND_ACTION_NOW, GATE, PERCEP_ACTION
from rsl_rl.env import VecEnv


def summed_action(a_blind: torch.Tensor, a_percep: torch.Tensor) -> torch.Tensor:
    """What the robot applies: the sum of both agents' actions (training, deploy controller, play)."""
    return a_blind + a_percep


def perceptive_obs(obs: TensorDict, keys: list[str], a_blind_now: torch.Tensor, gate: torch.Tensor) -> TensorDict:
    """The perceptive agent's view: its env groups plus this step's blind mean action and the gate I_t."""
    out = obs.select(*keys)  # a new TensorDict sharing the tensors: the blind agent's is untouched
    out[BLIND_ACTION_NOW] = a_blind_now
    out[GATE] = gate
    return out


class AgentActionObs(VecEnv):
    """The env with the agents' previous actions as observation groups `a_percep` and `a_blind`.

    The previous action, not the current mean, goes to the critics: a value function must depend on the state
    only, and the previous action is part of it (action delay, smoothness rewards); in stage 2 it also tells each
    critic the agents' shares. Both are zero after a reset.
    """

    def __init__(self, env: VecEnv) -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.device = env.device
        self.cfg = env.cfg
        self.a_percep = torch.zeros(env.num_envs, env.num_actions, device=env.device)
        self.a_blind = torch.zeros(env.num_envs, env.num_actions, device=env.device)

    @property
    def max_episode_length(self):
        return self.env.max_episode_length

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def __getattr__(self, name: str):
        # Everything else (terrain, curriculum, perception switch, ...) is the wrapped env's
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def get_observations(self) -> TensorDict:
        return self._with_actions(self.env.get_observations())

    def step(self, actions: torch.Tensor, a_blind: torch.Tensor | None = None, a_percep: torch.Tensor | None = None):
        """Apply `actions`; keep `a_blind` (default `actions`: stage 1) and `a_percep` (stage 2) for the next step."""
        obs, rewards, dones, extras = self.env.step(actions)
        reset = dones.view(-1, 1).bool()
        blind = actions if a_blind is None else a_blind
        self.a_blind = torch.where(reset, torch.zeros_like(blind), blind.to(self.device))
        if a_percep is not None:
            self.a_percep = torch.where(reset, torch.zeros_like(a_percep), a_percep.to(self.device))
        return self._with_actions(obs), rewards, dones, extras

    def _with_actions(self, obs: TensorDict) -> TensorDict:
        obs = obs.copy()  # shallow: never add keys to a TensorDict the env may keep
        obs[PERCEP_ACTION] = self.a_percep
        obs[BLIND_ACTION] = self.a_blind
        return obs
