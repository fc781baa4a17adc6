"""The optimizers of every learner (both agents, ROA's history encoder and estimator, the VAE)."""

from __future__ import annotations

from typing import Iterable

import torch

from rsl_rl.utils import resolve_optimizer


def make_optimizer(name: str, params: Iterable[torch.nn.Parameter], lr: float) -> torch.optim.Optimizer:
    """rsl-rl's `resolve_optimizer(name)(params, lr=lr)`, with Adam and AdamW fused: one kernel for all parameters
    instead of a few per tensor group, fewer ops in the host-bound updates (DESIGN.md, "Benchmarks")."""
    cls = resolve_optimizer(name)
    if cls in (torch.optim.Adam, torch.optim.AdamW):
        return cls(params, lr=lr, fused=True)
    return cls(params, lr=lr)
