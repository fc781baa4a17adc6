"""The perception-cooperation constraint (MBC paper, "VAE & Perception Cooperation Constraint Regularization").

    E_i = (1/n) sum_j (h_hat_ij - h_ij)^2          the frozen stage-1 VAE's reconstruction error of sample i's map
    D_i = tallest edge of the median-filtered map   (ours: mbc_rl/modules/heightmap_edges.py)
    I_i = 1 if E_i <= tau and D_i <= edge_tau       familiar terrain (stage-1-like): restrain the perceptive agent
    P   = (1/m) sum_i I_i sum_j mu_ij^2            over the perceptive actor's mean actions mu (m samples, k = 12)

The paper's equation and narrative put I_i = 1 on familiar maps (E_i <= tau); one sentence says the reverse, and we
follow the equation. P uses the actor's mean action, not the sampled one: the sample is stored data with no gradient
path to the actor, so only the mean lets P shape the policy. `PerceptionGate` computes (I_i, E_i) once per sample at
collection time; the perceptive agent's storage keeps I_i, so every epoch of an update sees the same gate.
The paper's test is E alone (edge_tau None). With fresh stage-1 VAEs E read 0.28 m pits familiar on 99 % of maps, D
on 3 % (docs/experiments/2026-12-18_gate_study.md), so the edge test is on by default (`gate.edge_test`).

Modes: "vae" (the paper), "always" (I_i = 1 everywhere: a plain action penalty, the "w/o VAE" ablation) and
"never" (I_i = 0: no penalty).
"""

from __future__ import annotations

import torch

from mbc_rl.modules.heightmap_edges import tallest_edge
from mbc_rl.modules.heightmap_vae import HeightmapVAE

GATE_MODES = ("vae", "always", "never")


def gated_action_penalty(mean_actions: torch.Tensor, gate: torch.Tensor) -> torch.Tensor:
    """P = mean_i gate_i * sum_j mu_ij^2: the batch mean over all m samples, gated ones contributing 0."""
    return (gate.view(-1) * mean_actions.pow(2).sum(dim=-1)).mean()


class PerceptionGate:
    """Familiarity test of height maps, as the indicator I_i: the frozen VAE's error against tau and, when edge_tau
    is set, the tallest edge against edge_tau (maps laid out on `grid`)."""

    def __init__(self, vae: HeightmapVAE | None, tau: float | None, mode: str = "vae",
                 edge_tau: float | None = None, grid: tuple[int, int] | None = None) -> None:
        if mode not in GATE_MODES:
            raise ValueError(f"gate mode must be one of {GATE_MODES}, got {mode!r}")
        if mode == "vae" and vae is None:
            raise ValueError("gate mode 'vae' needs the stage-1 VAE")
        self.vae = vae.freeze() if vae is not None else None
        self.tau = tau
        self.mode = mode
        self.grid = tuple(grid) if grid is not None else None
        self.edge_tau = None
        self.set_edge_tau(edge_tau)

    def set_edge_tau(self, edge_tau: float | None) -> None:
        """The edge test's threshold (None: the paper's E-only test)."""
        if edge_tau is not None and self.grid is None:
            raise ValueError("the edge test needs the height map's grid (nx, ny): the env has no heightmap_grid")
        self.edge_tau = float(edge_tau) if edge_tau is not None else None

    @property
    def ready(self) -> bool:
        """False until a threshold is known in mode 'vae' (a runner must load it before collecting)."""
        return self.mode != "vae" or self.tau is not None

    @torch.no_grad()
    def reconstruction_error(self, heightmaps: torch.Tensor) -> torch.Tensor:
        """E_i [N] (zeros without a VAE: nothing to log, nothing to gate on)."""
        if self.vae is None:
            return torch.zeros(heightmaps.shape[0], device=heightmaps.device)
        return self.vae.reconstruction_error(heightmaps)

    @torch.no_grad()
    def familiar(self, heightmaps: torch.Tensor, errors: torch.Tensor) -> torch.Tensor:
        """The test itself [N] (bool): E_i <= tau, and D_i <= edge_tau when the edge test is on."""
        if self.tau is None:
            raise RuntimeError("the perception gate has no tau: load a stage-1 (or stage-2) checkpoint first")
        known = errors <= self.tau
        if self.edge_tau is not None:
            known &= tallest_edge(heightmaps, self.grid) <= self.edge_tau
        return known

    @torch.no_grad()
    def __call__(self, heightmaps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(I [N] in {0., 1.}, E [N]) for a batch of maps [N, P]."""
        errors = self.reconstruction_error(heightmaps)
        if self.mode == "vae":
            return self.familiar(heightmaps, errors).to(errors.dtype), errors
        fill = 1.0 if self.mode == "always" else 0.0
        return torch.full_like(errors, fill), errors


class GateStatistics:
    """Rollout sums of I_i, E_i and I_i sum_j mu_ij^2, overall and per group (terrain type), kept on the device."""

    QUANTITIES = ("rate", "recon_error", "P")

    def __init__(self, num_groups: int, device: str | torch.device) -> None:
        self.num_groups = num_groups
        self.device = torch.device(device)
        self.reset()

    def reset(self) -> None:
        self.sums = torch.zeros(self.num_groups, len(self.QUANTITIES), device=self.device)
        self.counts = torch.zeros(self.num_groups, device=self.device)

    def add(self, gate: torch.Tensor, errors: torch.Tensor, mean_actions: torch.Tensor,
            groups: torch.Tensor | None = None) -> None:
        """One step's samples; `groups` [N] in [0, num_groups) (None: all in group 0)."""
        groups = torch.zeros_like(gate, dtype=torch.long) if groups is None else groups.long()
        values = torch.stack([gate, errors, gate * mean_actions.pow(2).sum(dim=-1)], dim=1).float()
        self.sums.index_add_(0, groups, values)
        self.counts.index_add_(0, groups, torch.ones_like(gate, dtype=self.counts.dtype))  # bincount would sync

    def summary(self, group_names: tuple[str, ...] | list[str] | None = None) -> dict[str, float]:
        """{'rate', 'recon_error', 'P'} over all samples, plus '<quantity>/<group>' and 'share/<group>' per seen
        group (P per group is the mean of I_i sum_j mu_ij^2 over that group's samples)."""
        total = self.counts.sum().clamp(min=1.0)
        out = dict(zip(self.QUANTITIES, (self.sums.sum(dim=0) / total).tolist()))
        if group_names is not None:
            means = (self.sums / self.counts.clamp(min=1.0).unsqueeze(1)).tolist()
            shares = (self.counts / total).tolist()
            for g, name in enumerate(group_names):
                if shares[g] > 0:
                    out.update({f"{q}/{name}": means[g][i] for i, q in enumerate(self.QUANTITIES)})
                    out[f"share/{name}"] = shares[g]
        return out
