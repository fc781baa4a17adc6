"""The blind agent's actor under Regularized Online Adaptation (ROA, Fu et al. 2023), as the MBC paper uses it.

    z_priv = priv_encoder(e_t)                    privileged env parameters -> latent (training rollouts)
    z_hist = history_encoder(proprio_history)     proprio history -> estimate of the latent (deploy)
    v_hat  = estimator(proprio_history)           proprio history -> base linear velocity estimate
    mu     = mlp([o_t, v_hat, z, a_percep])       the paper's s_blind = [o_t, v_hat, e_t, a_percep]

The latent source is `priv` by default and `history` inside `use_history_latent()`. PPO gradients never reach the
estimator or the history encoder (both enter the backbone detached); they have their own losses and optimizers
(mbc_rl/algorithms/roa_ppo.py). The exported policy (`as_jit` / `as_onnx`) is the deploy path: history encoder +
estimator + backbone, no privileged input. The critic is rsl-rl's stock `MLPModel` on the global state.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator

import torch
import torch.nn as nn
from tensordict import TensorDict

from mbc_rl.modules.deploy_policy import Deployable, DeployPolicy
from mbc_rl.obs_layout import HISTORY, PERCEP_ACTION, PRIV_ENV, PRIV_LIN_VEL, PRIVILEGED, PROPRIO
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, HiddenState
from rsl_rl.utils import resolve_nn_activation


class HistoryEncoder(nn.Module):
    """Adaptation module: a shared per-frame Linear, 1-D convolutions over time, a Linear to the latent.

    Convolutions over time (as extreme-parkour's StateHistoryEncoder) share weights across frames, so contact and
    slip patterns are detected wherever they sit in the window, with far fewer weights than an MLP on H*45 inputs.
    """

    def __init__(
        self,
        frame_dim: int,
        history_length: int,
        latent_dim: int,
        frame_embed_dim: int = 32,
        conv_channels: tuple[int, ...] | list[int] = (32, 16),
        conv_kernels: tuple[int, ...] | list[int] = (4, 2),
        conv_strides: tuple[int, ...] | list[int] = (2, 1),
        activation: str = "elu",
    ) -> None:
        super().__init__()
        if not len(conv_channels) == len(conv_kernels) == len(conv_strides):
            raise ValueError("conv_channels, conv_kernels and conv_strides must have the same length")
        self.frame_dim = frame_dim
        self.history_length = history_length
        self.frame_embed = nn.Sequential(nn.Linear(frame_dim, frame_embed_dim), resolve_nn_activation(activation))
        layers: list[nn.Module] = []
        length, channels = history_length, frame_embed_dim
        for out_channels, kernel, stride in zip(conv_channels, conv_kernels, conv_strides):
            length = (length - kernel) // stride + 1
            if length < 1:
                raise ValueError(f"history of {history_length} frames is too short for the conv stack {conv_kernels}")
            layers += [nn.Conv1d(channels, out_channels, kernel, stride), resolve_nn_activation(activation)]
            channels = out_channels
        self.convs = nn.Sequential(*layers)
        self.out = nn.Linear(length * channels, latent_dim)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        frames = history.reshape(-1, self.history_length, self.frame_dim)  # oldest first (DESIGN.md)
        x = self.frame_embed(frames).transpose(1, 2)  # [N, channels, time] for Conv1d
        return self.out(self.convs(x).flatten(1))


class RoaDeployPolicy(DeployPolicy):
    """What runs on the robot: (proprio, proprio_history, a_percep) -> mean action. No privileged input."""

    INPUTS = (PROPRIO, HISTORY, PERCEP_ACTION)

    def __init__(self, actor: RoaActor) -> None:
        super().__init__([actor.proprio_dim, actor.history_dim, actor.percep_action_dim])
        self.copy_actor_head(actor)
        self.estimator = copy.deepcopy(actor.estimator)
        self.history_encoder = copy.deepcopy(actor.history_encoder)
        self.proprio_dim = actor.proprio_dim
        self.history_length = actor.history_length
        self.percep_action_dim = actor.percep_action_dim

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, a_percep: torch.Tensor) -> torch.Tensor:
        o_t = self.obs_normalizer(proprio)
        frames = proprio_history.reshape(-1, self.history_length, self.proprio_dim)
        history = self.obs_normalizer(frames).reshape(-1, self.history_length * self.proprio_dim)
        latent = torch.cat([o_t, self.estimator(history), self.history_encoder(history), a_percep], dim=-1)
        return self.deterministic_output(self.mlp(latent))


class RoaActor(Deployable, MLPModel):
    """rsl-rl actor model whose latent is [o_t, v_hat, z, a_percep] built from four observation groups."""

    DEPLOY = RoaDeployPolicy  # what the exporters write

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        proprio_key: str = PROPRIO,
        history_key: str = HISTORY,
        privileged_key: str = PRIVILEGED,
        percep_action_key: str = PERCEP_ACTION,
        latent_dim: int = 16,
        priv_encoder_dims: tuple[int, ...] | list[int] = (256, 128),
        estimator_dims: tuple[int, ...] | list[int] = (256, 128),
        history_encoder_cfg: dict | None = None,
        activation: str = "elu",
        **model_kwargs,  # rsl-rl MLPModel's obs_normalization, distribution_cfg
    ) -> None:
        # Set before the base init, which calls _get_obs_dim and _get_latent_dim (dims come from the obs shapes)
        self.proprio_key, self.history_key = proprio_key, history_key
        self.privileged_key, self.percep_action_key = privileged_key, percep_action_key
        self.latent_dim = latent_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, **model_kwargs)
        self.priv_encoder = MLP(self.env_param_dim, latent_dim, priv_encoder_dims, activation)
        self.estimator = MLP(self.history_dim, self.lin_vel_dim, estimator_dims, activation)
        self.history_encoder = HistoryEncoder(self.proprio_dim, self.history_length, latent_dim,
                                              activation=activation, **(history_encoder_cfg or {}))
        self._latent_source = "priv"

    # --- observation layout -------------------------------------------------------------------------------------
    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        roles = [self.proprio_key, self.history_key, self.privileged_key, self.percep_action_key]
        missing = [k for k in roles if k not in obs_groups[obs_set]]
        if missing:
            raise ValueError(f"obs_groups['{obs_set}'] must list {roles}; missing {missing}")
        for key in roles:
            if obs[key].dim() != 2:
                raise ValueError(f"RoaActor needs flat observation groups, got {tuple(obs[key].shape)} for '{key}'")
        self.proprio_dim = obs[self.proprio_key].shape[-1]
        self.history_dim = obs[self.history_key].shape[-1]
        if self.history_dim % self.proprio_dim != 0:
            raise ValueError(f"history dim {self.history_dim} is not a multiple of the proprio dim {self.proprio_dim}")
        self.history_length = self.history_dim // self.proprio_dim
        privileged = obs[self.privileged_key]
        self.lin_vel_dim = privileged[:, PRIV_LIN_VEL].shape[-1]
        self.env_param_dim = privileged[:, PRIV_ENV].shape[-1]
        self.percep_action_dim = obs[self.percep_action_key].shape[-1]
        # The base class normalizes (and concatenates) only o_t; the other roles are handled in get_latent
        return [self.proprio_key], self.proprio_dim

    def _get_latent_dim(self) -> int:
        return self.proprio_dim + self.lin_vel_dim + self.latent_dim + self.percep_action_dim

    # --- the four pieces of the latent ---------------------------------------------------------------------------
    def normalized_history(self, obs: TensorDict) -> torch.Tensor:
        """History frames normalized with o_t's statistics (identity unless obs_normalization)."""
        frames = obs[self.history_key].reshape(-1, self.history_length, self.proprio_dim)
        return self.obs_normalizer(frames).reshape(-1, self.history_dim)

    def priv_latent(self, obs: TensorDict) -> torch.Tensor:
        return self.priv_encoder(obs[self.privileged_key][:, PRIV_ENV])

    def history_latent(self, obs: TensorDict) -> torch.Tensor:
        return self.history_encoder(self.normalized_history(obs))

    def estimate_velocity(self, obs: TensorDict) -> torch.Tensor:
        return self.estimator(self.normalized_history(obs))

    def true_velocity(self, obs: TensorDict) -> torch.Tensor:
        return obs[self.privileged_key][:, PRIV_LIN_VEL]

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        o_t = super().get_latent(obs)
        v_hat = self.estimate_velocity(obs).detach()  # trained by its regression loss only
        if self._latent_source == "history":
            z = self.history_latent(obs).detach()  # trained by the history-encoder loss only
        else:
            z = self.priv_latent(obs)
        return torch.cat([o_t, v_hat, z, obs[self.percep_action_key]], dim=-1)

    @contextlib.contextmanager
    def use_history_latent(self) -> Iterator[None]:
        """Act with z_hist instead of z_priv inside the block (history-encoder rollouts, evaluation, deploy)."""
        previous, self._latent_source = self._latent_source, "history"
        try:
            yield
        finally:
            self._latent_source = previous

    @property
    def latent_source(self) -> str:
        return self._latent_source

    def policy_parameters(self) -> list[nn.Parameter]:
        """Parameters PPO optimizes: backbone, priv encoder, action std; not the estimator or history encoder."""
        own = ("estimator.", "history_encoder.")
        return [p for name, p in self.named_parameters() if not name.startswith(own)]

    @torch.no_grad()
    def deploy_forward(self, obs: TensorDict) -> torch.Tensor:
        """Mean action as deployed (history encoder + estimator), from an observation TensorDict."""
        with self.use_history_latent():
            return self(obs)
