"""A small, fast stand-in for the Go2 env with the same observation contract (docs/DESIGN.md), for learner tests;
and a controller that holds fixed actions, for rollouts in the real env (zeros: stand in the default pose).

Dynamics are a stable linear system driven by the actions; v_t is a linear function of the recent proprio frames
(so the estimator can learn it); e_t is per-env, resampled at reset; the height map is a slope or a staircase
seen from a moving base. Rewards favour actions that track a per-env target.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from mbc_rl.controller import ControllerStep

PROPRIO_DIM = 45
HISTORY = 10
NUM_ENV_PARAMS = 20
GRID = (19, 13)  # x (forward) rows, y columns: 247 points


def synthetic_heightmaps(n: int, generator: torch.Generator, offset: torch.Tensor | None = None) -> torch.Tensor:
    """Slopes and staircases on a robot-centred 19 x 13 grid (0.1 m), heights clipped to [-1, 1] like the env's."""
    x = torch.linspace(-0.6, 1.2, GRID[0]).view(1, -1, 1)
    slope = (torch.rand(n, 1, 1, generator=generator) - 0.5) * 0.6
    step_h = torch.rand(n, 1, 1, generator=generator) * 0.15
    step_w = 0.25 + torch.rand(n, 1, 1, generator=generator) * 0.15
    phase = torch.rand(n, 1, 1, generator=generator) if offset is None else offset.view(-1, 1, 1)
    stairs = torch.rand(n, 1, 1, generator=generator) < 0.5
    surface = torch.where(stairs, -step_h * torch.floor(x / step_w + phase), -slope * x)
    return surface.expand(n, *GRID).reshape(n, -1).clamp(-1.0, 1.0)


class FakeLeggedEnv(VecEnv):
    def __init__(self, num_envs: int = 8, device: str = "cpu", max_episode_length: int = 16, seed: int = 0) -> None:
        self.num_envs = num_envs
        self.num_actions = 12
        self.heightmap_grid = GRID
        self.device = torch.device(device)
        self.max_episode_length = max_episode_length
        self.cfg = {"name": "fake"}
        self.generator = torch.Generator().manual_seed(seed)
        self.mixing = torch.randn(PROPRIO_DIM, 3, generator=self.generator) * 0.1
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.state = torch.zeros(num_envs, PROPRIO_DIM)
        self.history = torch.zeros(num_envs, HISTORY, PROPRIO_DIM)
        self.env_params = torch.zeros(num_envs, NUM_ENV_PARAMS)
        self.target = torch.zeros(num_envs, self.num_actions)
        self.terrain_phase = torch.zeros(num_envs)
        self.episode_reward = torch.zeros(num_envs)
        self.steps_taken = 0
        self._reset(torch.ones(num_envs, dtype=torch.bool))

    def _reset(self, mask: torch.Tensor) -> None:
        n = int(mask.sum())
        self.state[mask] = torch.randn(n, PROPRIO_DIM, generator=self.generator) * 0.1
        self.env_params[mask] = torch.rand(n, NUM_ENV_PARAMS, generator=self.generator)
        self.target[mask] = torch.randn(n, self.num_actions, generator=self.generator) * 0.3
        self.terrain_phase[mask] = torch.rand(n, generator=self.generator)
        self.history[mask] = self.state[mask].unsqueeze(1).expand(n, HISTORY, PROPRIO_DIM)
        self.episode_length_buf[mask] = 0
        self.episode_reward[mask] = 0.0

    def get_observations(self) -> TensorDict:
        v = (self.history[:, -3:] @ self.mixing).mean(dim=1)
        heightmap = synthetic_heightmaps(self.num_envs, torch.Generator().manual_seed(1), self.terrain_phase)
        return TensorDict({
            "proprio": self.state.clone(),
            "proprio_history": self.history.flatten(1).clone(),
            "privileged": torch.cat([v, self.env_params], dim=1),
            "heightmap": heightmap,
        }, batch_size=[self.num_envs]).to(self.device)

    def step(self, actions: torch.Tensor):
        actions = actions.cpu().clamp(-10.0, 10.0)
        self.last_actions = actions.clone()  # what the env applied, for tests of the action wrappers
        self.steps_taken += 1
        drive = torch.zeros_like(self.state)
        drive[:, :12] = actions
        drive[:, -12:] = actions  # last action, as in the real proprio layout
        noise = torch.randn(self.state.shape, generator=self.generator) * 0.01
        self.state = 0.8 * self.state + 0.2 * drive * (1.0 + self.env_params[:, :1]) + noise
        self.history = torch.cat([self.history[:, 1:], self.state.unsqueeze(1)], dim=1)
        self.terrain_phase = (self.terrain_phase + 0.05) % 1.0
        rewards = -(actions - self.target).pow(2).mean(dim=1)
        self.episode_reward += rewards
        self.episode_length_buf += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        dones = time_outs.clone()
        extras = {"time_outs": time_outs.to(self.device), "log": {}}
        if dones.any():
            extras["log"]["/Episode_Reward/tracking"] = (self.episode_reward[dones] / self.max_episode_length).mean()
            self._reset(dones)
        extras["log"]["/Curriculum/terrain_level"] = torch.tensor(float(self.steps_taken % 5))
        return self.get_observations(), rewards.to(self.device), dones.to(self.device), extras


class ConstantActions:
    """A controller that holds each robot's action fixed: rollout() needs only these four methods."""

    def __init__(self, actions: torch.Tensor) -> None:
        self.actions = actions

    def check_obs(self, obs) -> None:
        pass

    def begin(self, num_envs: int) -> None:
        pass

    def act(self, obs) -> ControllerStep:
        n = self.actions.shape[0]
        zero = torch.zeros_like(self.actions)
        return ControllerStep(actions=self.actions, a_blind=self.actions, a_percep=zero, joint_targets=zero,
                              recon_error=torch.zeros(n), familiar=torch.ones(n, dtype=torch.bool))

    def reset_envs(self, dones) -> None:
        pass
