"""The base of the stateless export modules (TorchScript / ONNX, mbc_rl/export.py): named tensor inputs, mean
actions out, rsl-rl's exporter interface (`reset`, `get_dummy_inputs`, `input_names`, `output_names`), and the
actors' side of it (`Deployable`: `as_jit` / `as_onnx` give the deploy module, never the training forward)."""

from __future__ import annotations

import copy

import torch
import torch.nn as nn


class DeployPolicy(nn.Module):
    """Subclasses set INPUTS / OUTPUTS and `input_dims` (one width per input) and write `forward`."""

    is_recurrent: bool = False
    INPUTS: tuple[str, ...] = ()
    OUTPUTS: tuple[str, ...] = ("actions",)
    __jit_unused_properties__ = ["input_names", "output_names"]  # host-side metadata, not part of the graph

    def __init__(self, input_dims: list[int]) -> None:
        super().__init__()
        self.input_dims = list(input_dims)

    def copy_actor_head(self, actor: nn.Module) -> None:
        """The actor's normalizer, MLP and mean-action output, copied: later training leaves an export unchanged."""
        self.obs_normalizer = copy.deepcopy(actor.obs_normalizer)
        self.mlp = copy.deepcopy(actor.mlp)
        self.deterministic_output = actor.distribution.as_deterministic_output_module() if actor.distribution \
            is not None else nn.Identity()

    @torch.jit.export
    def reset(self) -> None:
        """Stateless: nothing to reset (kept for rsl-rl's exporter interface)."""

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return tuple(torch.zeros(1, dim) for dim in self.input_dims)

    @property
    def input_names(self) -> list[str]:
        return list(self.INPUTS)

    @property
    def output_names(self) -> list[str]:
        return list(self.OUTPUTS)


class Deployable:
    """Mixin for an rsl-rl actor model: its exporters get `DEPLOY(actor)`, the deploy path alone."""

    DEPLOY: type[DeployPolicy]

    def as_jit(self) -> DeployPolicy:
        return self.DEPLOY(self)

    def as_onnx(self, verbose: bool = False) -> DeployPolicy:
        return self.as_jit()


class MethodDeployPolicy(DeployPolicy):
    """A comparison method's deploy path with MBC's controller contract: (proprio, proprio_history, heightmap,
    last_state) -> (actions, state); `state` goes back in as `last_state` at the next step (zeros at an episode
    start): a GRU's hidden state, or one unused zero for a feed-forward policy. Subclasses write `act` (or their own
    forward)."""

    INPUTS = ("proprio", "proprio_history", "heightmap", "last_state")
    OUTPUTS = ("actions", "state")
    STATELESS_DIM = 1  # a feed-forward policy's state: ONNX needs a non-empty tensor

    def __init__(self, actor: nn.Module, obs_dims: list[int], state_dim: int = STATELESS_DIM) -> None:
        if type(self).forward is MethodDeployPolicy.forward and not hasattr(self, "act"):
            raise TypeError(f"{type(self).__name__} must define act(proprio, proprio_history, heightmap) or forward")
        super().__init__([*obs_dims, state_dim])
        self.copy_actor_head(actor)
        self.state_dim = state_dim

    def forward(self, proprio: torch.Tensor, proprio_history: torch.Tensor, heightmap: torch.Tensor,
                last_state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.act(proprio, proprio_history, heightmap), torch.zeros_like(last_state)
