"""The tallest edge in a height map: the gate's second familiarity test, the one no VAE needs (docs/DESIGN.md, "The
perception-cooperation regularizer").

    M   = 3x3 median filter of the map on its nx x ny grid (full windows only: (nx-2) x (ny-2))
    D_i = max |M[a] - M[b]| over grid neighbours a, b (along x and along y)      in the map's units (m at scale 1)

A VAE trained on stage 1's steps (<= 0.15 m) and boxes (<= 0.18 m) reconstructs a 0.3 m pit edge almost as well as a step (measured:
docs/experiments/2026-12-18_gate_study.md), so E alone reads pits and highlands familiar. D reads the edge itself:
the median removes the sensor's isolated spikes, a riser, box or pit wall survives it. Its threshold is measured
like tau, as the max over stage 1's held-out maps (`HeightmapVAETrainer.compute_tau`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def tallest_edge(maps: torch.Tensor, grid: tuple[int, int], chunk: int = 16384) -> torch.Tensor:
    """D [N] for maps [N, nx * ny] laid out row-major with x the slow axis (envs/heightmap.py)."""
    nx, ny = grid
    if maps.shape[-1] != nx * ny:
        raise ValueError(f"height maps have {maps.shape[-1]} points, the grid {nx} x {ny} has {nx * ny}")
    if nx < 4 or ny < 4:
        raise ValueError(f"the edge test needs a grid of at least 4 x 4 points (a 3x3 median, then neighbours), "
                         f"got {nx} x {ny}")
    out = []
    for m in maps.reshape(-1, nx * ny).split(chunk):  # unfold makes 9 copies: chunks bound the memory
        med = F.unfold(m.view(-1, 1, nx, ny), 3).median(dim=1).values.view(-1, nx - 2, ny - 2)
        dx = (med[:, 1:, :] - med[:, :-1, :]).abs().amax(dim=(1, 2))
        dy = (med[:, :, 1:] - med[:, :, :-1]).abs().amax(dim=(1, 2))
        out.append(torch.maximum(dx, dy))
    return torch.cat(out) if out else maps.new_zeros(0)
