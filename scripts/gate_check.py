"""How the perception gate's familiarity test reads each terrain type: the frozen VAE's reconstruction error E of
height maps taken all over the tiles, on the clean map and on the sensor's noisy one, against tau.

Maps are sampled at random points and headings on a grid with one column per type (rows at difficulty 0, 0.5 and
1), the base at the nominal height above the ground below it: no robot, no policy, so the test sees the terrain
alone. The gate asks for >= 0.9 familiar on the stage-1 types and <= 0.2 on the types stage 1 never saw. Each type
reads the paper's test (E <= tau: `familiar`) and ours with the edge test (and tallest edge <= edge_tau:
`familiar_edge`). edge_tau is the checkpoint's; a checkpoint from before the edge test gets it measured here, as the
max tallest edge over the noisy maps of the stage-1 types (the value to pass as gate.edge_tau).

    python scripts/gate_check.py --checkpoint resources/policies/go2_mbc/stage2.pt --maps 2000
"""

from __future__ import annotations

import argparse
import json

import torch

from configs.terrain import HeightMapCfg, HeightNoiseCfg, TERRAIN_TYPES, TerrainCfg
from envs.heightmap import HeightMapSensor, TerrainHeightSampler
from envs.terrain import Terrain
from mbc_rl.controller import load_controller
from mbc_rl.modules.heightmap_edges import tallest_edge

STAGE1_TYPES = ("flat", "slope", "stairs_up", "stairs_down", "discrete")  # familiar: the VAE trained on these


def sample_maps(terrain: Terrain, sensor: HeightMapSensor, n: int, gen: torch.Generator, noisy: bool):
    """[T, n, P] maps per type column (row drawn uniformly), the same points for clean and noisy (seeded)."""
    L, out = terrain.cfg.tile_size, []
    for col in range(terrain.num_cols):
        u = torch.rand(n, 3, generator=gen)
        row = torch.randint(0, terrain.num_rows, (n,), generator=gen)
        xy = torch.stack([(row + u[:, 0]) * L, (col + u[:, 1]) * L], dim=1)
        yaw = (2 * u[:, 2] - 1) * torch.pi
        ground = sensor.sampler.heights(xy)
        base = torch.cat([xy, (ground + sensor.cfg.nominal_height)[:, None]], dim=1)
        out.append(sensor.compute(base, yaw, noisy=noisy))
    return torch.stack(out)


def gate_check(checkpoint: str, maps: int, seed: int = 0) -> dict:
    controller = load_controller(checkpoint, "cpu")
    terrain = Terrain(TerrainCfg(mix={k: 1.0 for k in TERRAIN_TYPES}, num_rows=3, num_cols=len(TERRAIN_TYPES),
                                 border_size=2.0, seed=seed))
    sampler = TerrainHeightSampler(terrain, "cpu")
    sensor = HeightMapSensor(HeightMapCfg(), sampler, maps, "cpu")
    grid, names = (sensor.nx, sensor.ny), terrain.tile_names[0]
    per_kind = {}
    for kind, noisy in (("clean", False), ("noisy", True)):
        gen = torch.Generator().manual_seed(seed)
        sensor = HeightMapSensor(HeightMapCfg(), sampler, maps, "cpu", noise=HeightNoiseCfg(enabled=noisy), generator=gen)
        per_kind[kind] = sample_maps(terrain, sensor, maps, torch.Generator().manual_seed(seed), noisy)
    edges = {kind: [tallest_edge(m, grid) for m in per_type] for kind, per_type in per_kind.items()}
    edge_tau, source = controller.gate.edge_tau, "checkpoint"
    if edge_tau is None:  # from before the edge test: stage 1's threshold rule on this grid's stage-1 types
        edge_tau = max(d.max().item() for name, d in zip(names, edges["noisy"]) if name in STAGE1_TYPES)
        source = "measured here: max over the stage-1 types' noisy maps"
    out = {"checkpoint": checkpoint, "tau": controller.tau, "edge_tau": edge_tau, "edge_tau_source": source,
           "maps_per_type": maps, "types": {}}
    for kind, per_type in per_kind.items():
        for name, m, d in zip(names, per_type, edges[kind]):
            with torch.no_grad():
                e = controller.vae.reconstruction_error(m)
            row = out["types"].setdefault(name, {"stage1_type": name in STAGE1_TYPES})
            row[kind] = {"familiar": (e <= controller.tau).float().mean().item(),
                         "familiar_edge": ((e <= controller.tau) & (d <= edge_tau)).float().mean().item(),
                         "E_median": e.median().item(), "E_p90": e.quantile(0.9).item(),
                         "edge_median": d.median().item()}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="resources/policies/go2_mbc/stage2.pt")
    p.add_argument("--maps", type=int, default=2000, help="maps per terrain type")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(json.dumps(gate_check(args.checkpoint, args.maps, args.seed), indent=2))


if __name__ == "__main__":
    main()
