"""The gate's edge test: the tallest edge of the 3x3-median map (mbc_rl/modules/heightmap_edges.py), its threshold
measured in stage 1 on the held-out maps, and its place in the gate, the stage-2 hand-off and the controller."""

from __future__ import annotations

import pytest
import torch

from configs.terrain import HeightMapCfg, HeightNoiseCfg, TerrainCfg
from envs.heightmap import HeightMapSensor, TerrainHeightSampler
from envs.terrain import Terrain
from mbc_rl import checkpoint as ckpt
from mbc_rl.algorithms.perception_gate import PerceptionGate
from mbc_rl.controller import load_controller
from mbc_rl.modules.heightmap_edges import tallest_edge
from mbc_rl.modules.heightmap_vae import HeightmapVAE, HeightmapVAETrainer
from tests.fake_env import GRID
from tests.test_multi_agent import make_runner

NX, NY = GRID


def step_map(height: float, at_row: int = 9) -> torch.Tensor:
    """A [1, P] map with a riser of `height` across the grid between x rows at_row - 1 and at_row."""
    m = torch.zeros(NX, NY)
    m[at_row:] = -height  # ground higher ahead reads negative (base_z - ground - nominal)
    return m.view(1, -1)


def test_the_tallest_edge_reads_a_riser_and_ignores_spikes():
    assert tallest_edge(step_map(0.3), GRID).item() == pytest.approx(0.3)
    spikes = torch.zeros(NX, NY)
    spikes[5, 5] = spikes[12, 8] = spikes[2, 10] = 1.0  # the sensor's outliers: single points
    assert tallest_edge(spikes.view(1, -1), GRID).item() == 0.0
    # along y as well as x, and the largest of several
    m = torch.zeros(NX, NY)
    m[:, 7:] = 0.1
    m[12:, :] += 0.25
    assert tallest_edge(m.view(1, -1), GRID).item() == pytest.approx(0.25)
    with pytest.raises(ValueError, match="247 points, the grid 10 x 13"):
        tallest_edge(step_map(0.1), (10, 13))


def test_on_the_real_sensor_a_taller_step_reads_taller():
    """Noisy maps over straight 0.10 m and 0.25 m stairs: the median removes the noise, the riser stays."""
    out = {}
    for h in (0.10, 0.25):
        cfg = TerrainCfg(mix={"stairs_up": 1.0}, num_rows=1, num_cols=1, border_size=1.0, step_height=(h, h),
                         step_width=(0.31, 0.31), stairs_layout="straight", boxes=False)
        sampler = TerrainHeightSampler(Terrain(cfg), "cpu")
        gen = torch.Generator().manual_seed(0)
        sensor = HeightMapSensor(HeightMapCfg(), sampler, 64, "cpu", noise=HeightNoiseCfg(), generator=gen)
        xy = torch.stack([torch.full((64,), 6.0), 4.0 + torch.linspace(-1, 1, 64)], dim=1)  # on the flight
        base = torch.cat([xy, (sampler.heights(xy) + 0.3)[:, None]], dim=1)
        out[h] = tallest_edge(sensor.compute(base, torch.zeros(64), noisy=True), (sensor.nx, sensor.ny))
    assert (out[0.10] < 0.18).all() and (out[0.25] > 0.2).all()


def test_the_trainer_measures_edge_tau_on_the_held_out_maps_and_keeps_it():
    torch.manual_seed(0)
    trainer = HeightmapVAETrainer(HeightmapVAE(NX * NY), num_envs=4, device="cpu", holdout_fraction=0.5, grid=GRID)
    maps = torch.zeros(1, 4, NX * NY)
    maps[0] = torch.cat([step_map(h) for h in (0.05, 0.12, 0.3, 0.4)])
    trainer.update(maps)
    trainer.compute_tau()
    held = trainer.holdout_mask.nonzero().view(-1)
    assert trainer.edge_tau == pytest.approx(max((0.05, 0.12, 0.3, 0.4)[i] for i in held.tolist()))
    assert trainer.tau_stats["edge_tau"] == trainer.edge_tau
    state = trainer.state_dict()
    assert state["vae_edge_tau"] == trainer.edge_tau and state["vae_map_grid"] == GRID
    other = HeightmapVAETrainer(HeightmapVAE(NX * NY), num_envs=4, device="cpu", grid=GRID)
    other.load_state_dict(state)
    assert other.edge_tau == trainer.edge_tau
    del state["vae_edge_tau"]  # a checkpoint from before the edge test
    other.load_state_dict(state)
    assert other.edge_tau is None
    blind = HeightmapVAETrainer(HeightmapVAE(NX * NY), num_envs=4, device="cpu")  # no grid: no edge test
    blind.update(maps)
    blind.compute_tau()
    assert blind.edge_tau is None and blind.tau is not None


def test_the_gate_needs_both_tests():
    vae = HeightmapVAE(NX * NY)
    maps = torch.cat([step_map(0.1), step_map(0.4)])
    errors = vae.freeze().reconstruction_error(maps)
    paper = PerceptionGate(vae, tau=float(errors.max()) + 1.0)
    assert paper(maps)[0].tolist() == [1.0, 1.0]  # E alone: both familiar
    ours = PerceptionGate(vae, tau=float(errors.max()) + 1.0, edge_tau=0.2, grid=GRID)
    assert ours(maps)[0].tolist() == [1.0, 0.0]  # the 0.4 m edge is new
    strict = PerceptionGate(vae, tau=float(errors.min()) - 1.0, edge_tau=0.2, grid=GRID)
    assert strict(maps)[0].tolist() == [0.0, 0.0]  # E still decides where the edge is small
    with pytest.raises(ValueError, match="grid"):
        PerceptionGate(vae, tau=0.1, edge_tau=0.2)


def test_stage2_takes_edge_tau_from_stage1_or_the_config(stage1_path, tmp_path):
    state = ckpt.load_checkpoint(stage1_path)
    assert state["vae_edge_tau"] is not None and tuple(state["vae_map_grid"]) == GRID  # measured in stage 1
    runner = make_runner(stage1_path)
    assert runner.gate.edge_tau == state["vae_edge_tau"] and runner.stage1_info["edge_tau_measured"] is not None
    assert make_runner(stage1_path, gate__edge_tau=0.3).gate.edge_tau == 0.3
    assert make_runner(stage1_path, gate__edge_test=False).gate.edge_tau is None
    old = {**state, "vae_edge_tau": None}
    ckpt.atomic_save(old, tmp_path / "model_9.pt")
    with pytest.raises(ValueError, match="gate.edge_tau.*gate_check.*gate.edge_test=false"):
        make_runner(tmp_path / "model_9.pt")
    assert make_runner(tmp_path / "model_9.pt", gate__edge_tau=0.25).gate.edge_tau == 0.25
    assert make_runner(tmp_path / "model_9.pt", gate__use_vae=False).gate.edge_tau is None  # no VAE gate, no test
    # the controller's familiar read-out is the gate's test
    controller = load_controller(stage1_path)
    assert controller.gate.edge_tau == state["vae_edge_tau"]
    assert load_controller(tmp_path / "model_9.pt").gate.edge_tau is None


def test_a_stage2_file_keeps_its_edge_tau_and_the_config_can_add_one(stage1_path, tmp_path):
    first = make_runner(stage1_path, log_dir=tmp_path / "run")
    first.save(str(tmp_path / "s2.pt"))
    saved = ckpt.load_checkpoint(tmp_path / "s2.pt")
    assert saved["edge_tau"] == first.gate.edge_tau is not None and tuple(saved["vae_map_grid"]) == GRID
    resumed = make_runner(None)
    resumed.load(str(tmp_path / "s2.pt"))
    assert resumed.gate.edge_tau == first.gate.edge_tau
    ckpt.atomic_save({**saved, "edge_tau": None}, tmp_path / "old.pt")  # a run from before the edge test
    old = make_runner(None)
    old.load(str(tmp_path / "old.pt"))
    assert old.gate.edge_tau is None  # E alone, as it trained (the runner says how to add the test)
    added = make_runner(None, gate__edge_tau=0.3)
    added.load(str(tmp_path / "old.pt"))
    assert added.gate.edge_tau == 0.3
    off = make_runner(None, gate__edge_test=False)
    off.load(str(tmp_path / "s2.pt"))
    assert off.gate.edge_tau is None
