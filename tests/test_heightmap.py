"""Exact height sampler vs MuJoCo ray casts, height-map sensor, its noise and the perception switch (CPU)."""

import math

import mujoco
import numpy as np
import pytest
import torch

from configs import terrain as tc
from configs.terrain import TERRAIN_TYPES, HeightMapCfg, HeightNoiseCfg, PerceptionFailureCfg, TerrainCfg
from envs.heightmap import HeightMapSensor, HeightNoise, PerceptionFailure, TerrainHeightSampler
from envs.terrain import Terrain

DT = 0.02  # policy step, 50 Hz


@pytest.fixture(scope="module")
def every_type() -> Terrain:
    cfg = TerrainCfg(mix={k: 1.0 for k in TERRAIN_TYPES}, num_rows=2, num_cols=len(TERRAIN_TYPES), border_size=1.0,
                     slope_roughness=0.05)
    return Terrain(cfg)


@pytest.fixture(scope="module")
def every_type_model(every_type):
    spec = mujoco.MjSpec()
    every_type.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def mj_ray_heights(m, d, xy: np.ndarray, top: float) -> np.ndarray:
    gid = np.zeros(1, np.int32)
    down = np.array([0.0, 0.0, -1.0])
    dist = np.array([mujoco.mj_ray(m, d, np.array([x, y, top]), down, None, 1, -1, gid) for x, y in xy])
    assert (dist >= 0).all(), "a ray missed the terrain"
    return top - dist


def tile_points(terrain: Terrain, row: int, col: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Random points, and points next to grid vertices and cell diagonals, inside one tile.

    The near-edge points sit 1e-3 of a cell off the triangle edges: a ray exactly on a shared
    edge can slip between MuJoCo's two triangles and report the hfield's bottom instead.
    """
    L = terrain.cfg.tile_size
    lo = np.array([row * L, col * L])
    pts = [lo + rng.uniform(0, L, (n, 2))]
    k = rng.integers(0, terrain.tile_cells, (n // 4, 2))
    eps = np.array([1e-3, -1e-3])
    pts.append(lo + (k + eps) * terrain.horizontal_scale)
    f = rng.uniform(0, 1, (n // 4, 1))
    pts.append(lo + (k + f + eps) * terrain.horizontal_scale)
    return np.concatenate(pts)


def face_spread(terrain: Terrain, xy: np.ndarray) -> np.ndarray:
    """Height range within 2.5 cm of each point: box faces are vertical where the sampled heights ramp over one cell,
    so next to a face the sampler reads between its two levels, elsewhere exactly MuJoCo's ground."""
    ring = np.array([[dx, dy] for dx in (-0.025, 0, 0.025) for dy in (-0.025, 0, 0.025)])
    return np.ptp(terrain.height_at((xy[:, None] + ring).reshape(-1, 2)).reshape(len(xy), -1), axis=1)


def test_sampler_matches_mj_ray_on_every_type(every_type, every_type_model):
    m, d = every_type_model
    sampler = TerrainHeightSampler(every_type, "cpu")
    rng = np.random.default_rng(0)
    top = float(every_type.heights.max()) + 1.0
    for r in range(every_type.num_rows):
        for c in range(every_type.num_cols):
            xy = tile_points(every_type, r, c, 1500, rng)
            ray = mj_ray_heights(m, d, xy, top)
            ours = sampler.heights(torch.tensor(xy, dtype=torch.float32)).numpy()
            spread = face_spread(every_type, xy)
            err = np.abs(ours - ray)
            name = every_type.tile(r, c).type_name
            assert err[spread < 1e-6].max() < 0.01, f"{name} row {r}: {err[spread < 1e-6].max():.4f} m"
            assert np.all(err <= spread + 0.01), f"{name} row {r}: {(err - spread).max():.4f} m past a face's levels"
    # the same float32 points for both: on a 1 m wall over one 0.02 m cell, float32's ~8e-6 m at x = 70 m is 4e-4 m
    xy = np.random.default_rng(1).uniform(-1.0, [17.0, 73.0], (4000, 2)).astype(np.float32)
    assert np.allclose(every_type.height_at(xy), sampler.heights(torch.tensor(xy)).numpy(), atol=2e-4)


def test_triangulation_diagonal_is_the_one_mujoco_uses():
    """Random vertex heights: only the (i, j)-(i+1, j+1) diagonal reproduces the rays."""
    t = Terrain(TerrainCfg(mix={"flat": 1.0}, tile_size=1.0, num_rows=1, num_cols=1, border_size=0.5, horizontal_scale=0.1))
    t.heights[:] = np.random.default_rng(2).uniform(-0.3, 0.3, t.heights.shape).astype(np.float32)
    spec = mujoco.MjSpec()
    t.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    xy = np.random.default_rng(3).uniform(-0.5, 1.5, (3000, 2))
    ray = mj_ray_heights(m, d, xy, 1.0)
    ours = TerrainHeightSampler(t, "cpu").heights(torch.tensor(xy, dtype=torch.float32)).numpy()
    assert np.abs(ours - ray).max() < 1e-4
    # the other diagonal, (i+1, j)-(i, j+1), disagrees by centimetres
    H, hs = t.heights.astype(np.float64), t.horizontal_scale
    u, v = (xy[:, 0] + 0.5) / hs, (xy[:, 1] + 0.5) / hs
    i, j = np.minimum(u.astype(int), H.shape[0] - 2), np.minimum(v.astype(int), H.shape[1] - 2)
    fu, fv = u - i, v - j
    h00, h10, h01, h11 = H[i, j], H[i + 1, j], H[i, j + 1], H[i + 1, j + 1]
    other = np.where(fu + fv <= 1, h00 + fu * (h10 - h00) + fv * (h01 - h00),
                     h11 + (1 - fu) * (h01 - h11) + (1 - fv) * (h10 - h11))
    assert np.abs(other - ray).max() > 0.05


def test_sampler_matches_mujoco_warp_rays():
    import warp as wp
    import mujoco_warp as mjw

    wp.config.quiet = True
    t = Terrain(TerrainCfg(mix={"stairs_up": 1.0, "gap": 1.0, "pillars": 1.0}, tile_size=4.0, num_rows=1, num_cols=3,
                           border_size=0.5, platform_size=1.0, gap_spacing=0.7, pillar_distance=(1.2, 1.2), pillar_jitter=0.0))
    spec = mujoco.MjSpec()
    t.add_to_spec(spec)
    mjm = spec.compile()
    n = 600
    rng = np.random.default_rng(4)
    xy = np.stack([rng.uniform(0, 4, n), rng.uniform(0, 12, n)], -1)
    top = float(t.heights.max()) + 1.0
    with wp.ScopedDevice("cpu"):
        m, d = mjw.put_model(mjm), mjw.make_data(mjm, nworld=1)
        mjw.kinematics(m, d)
        pnt = wp.array(np.concatenate([xy, np.full((n, 1), top)], 1)[None].astype(np.float32), dtype=wp.vec3)
        vec = wp.array(np.tile([0.0, 0.0, -1.0], (1, n, 1)).astype(np.float32), dtype=wp.vec3)
        dist, geomid = wp.zeros((1, n), dtype=float), wp.zeros((1, n), dtype=int)
        normal = wp.zeros((1, n), dtype=wp.vec3)
        groups = wp.types.vector(6, wp.float32)(-1.0, -1.0, -1.0, -1.0, -1.0, -1.0)
        mjw.rays(m, d, pnt, vec, groups, True, wp.array(np.full(n, -1, np.int32), dtype=int), dist, geomid, normal)
        wp.synchronize()
    assert (geomid.numpy() >= 0).all()  # every ray hit the ground (boxes or hfield blocks)
    ray = top - dist.numpy()[0]
    ours = TerrainHeightSampler(t, "cpu").heights(torch.tensor(xy, dtype=torch.float32)).numpy()
    spread = face_spread(t, xy)
    assert np.abs(ours - ray)[spread < 1e-6].max() < 0.01
    assert np.all(np.abs(ours - ray) <= spread + 0.01)
    assert ray.max() > 0.5 and ray.min() < -0.5  # the rays did hit pillars and gaps


def test_sampler_off_grid_reads_the_border(every_type):
    s = TerrainHeightSampler(every_type, "cpu")
    far = torch.tensor([[-50.0, 3.0], [3.0, -50.0], [500.0, 500.0], [-1.0, -1.0]])
    assert torch.equal(s.heights(far), torch.zeros(4))
    shape = s.heights(torch.zeros(2, 3, 5, 2)).shape
    assert shape == (2, 3, 5)


def test_plane_sampler_is_zero():
    s = TerrainHeightSampler(Terrain(tc.flat()), "cpu")
    assert torch.equal(s.heights(torch.randn(7, 2) * 30), torch.zeros(7))


# ---- sensor ----

@pytest.fixture(scope="module")
def plane_sampler():
    return TerrainHeightSampler(Terrain(tc.flat()), "cpu")


def test_sensor_grid_layout(plane_sampler):
    s = HeightMapSensor(HeightMapCfg(), plane_sampler, 2, "cpu")
    assert (s.nx, s.ny, s.num_points) == (19, 13, 247)
    p = s.points_local
    assert p[0].tolist() == pytest.approx([-0.6, -0.6])
    assert p[1].tolist() == pytest.approx([-0.6, -0.5])  # y is the fast axis
    assert p[13].tolist() == pytest.approx([-0.5, -0.6])
    assert p[-1].tolist() == pytest.approx([1.2, 0.6])


def test_sensor_points_follow_the_yaw(plane_sampler):
    s = HeightMapSensor(HeightMapCfg(x_range=(1.0, 1.0), y_range=(0.0, 0.5), spacing=0.5), plane_sampler, 2, "cpu")
    base = torch.tensor([[2.0, 3.0, 0.3], [0.0, 0.0, 0.3]])
    w = s.points_world(base, torch.tensor([math.pi / 2, math.pi]))
    assert torch.allclose(w[0], torch.tensor([[2.0, 4.0], [1.5, 4.0]]), atol=1e-6)  # forward = +y, left = -x
    assert torch.allclose(w[1], torch.tensor([[-1.0, 0.0], [-1.0, -0.5]]), atol=1e-6)


def test_sensor_values_on_flat_ground(plane_sampler):
    s = HeightMapSensor(HeightMapCfg(), plane_sampler, 3, "cpu")
    m = s.compute(torch.tensor([[0.0, 0.0, 0.3], [5.0, 1.0, 0.5], [0.0, 0.0, 3.0]]), torch.zeros(3))
    assert torch.equal(m[0], torch.zeros(247))
    assert torch.allclose(m[1], torch.full((247,), 0.2))
    assert torch.equal(m[2], torch.ones(247))  # clipped
    s2 = HeightMapSensor(HeightMapCfg(scale=2.0, clip=0.1), plane_sampler, 1, "cpu")
    assert torch.allclose(s2.compute(torch.tensor([[0.0, 0.0, 0.5]]), torch.zeros(1)), torch.full((1, 247), 0.2))


def test_sensor_matches_the_terrain(every_type):
    s = HeightMapSensor(HeightMapCfg(), TerrainHeightSampler(every_type, "cpu"), 64, "cpu")
    g = torch.Generator().manual_seed(0)
    base = torch.stack([torch.rand(64, generator=g) * 16, torch.rand(64, generator=g) * 72, torch.rand(64, generator=g)], 1)
    yaw = (torch.rand(64, generator=g) * 2 - 1) * math.pi
    m = s.compute(base, yaw)
    ground = every_type.height_at(s.points_world(base, yaw).double().numpy())
    expected = np.clip(base[:, 2:].numpy() - ground - 0.3, -1, 1)
    assert np.allclose(m.numpy(), expected, atol=2e-4)


def test_sensor_sees_a_gap_and_a_pillar_ahead():
    t = Terrain(tc.gap(0.45, num_rows=1, num_cols=1))
    s = HeightMapSensor(HeightMapCfg(), TerrainHeightSampler(t, "cpu"), 1, "cpu")
    cx, cy = t.tile_origins[0, 0, :2]
    inner = t.tile(0, 0).params["rings"][0]
    base = torch.tensor([[cx + inner - 0.6, cy, 0.3]], dtype=torch.float32)  # gap starts 0.6 m ahead
    m = s.compute(base, torch.zeros(1)).reshape(19, 13)
    x = s.points_local[:, 0].reshape(19, 13)[:, 0]
    ahead = (x > 0.65) & (x < 0.6 + 0.45 - 0.05)
    assert torch.allclose(m[ahead], torch.ones_like(m[ahead]), atol=1e-5)  # 1 m deep: at the clip
    assert torch.equal(m[x < 0.55], torch.zeros_like(m[x < 0.55]))

    t = Terrain(tc.pillars(0.6, 1.4, num_rows=1, num_cols=1))
    s = HeightMapSensor(HeightMapCfg(), TerrainHeightSampler(t, "cpu"), 1, "cpu")
    px, py = t.tile(0, 0).params["centres"][0]
    cx, cy = t.tile_origins[0, 0, :2]
    base = torch.tensor([[cx + px - 1.0, cy + py, 0.3]], dtype=torch.float32)  # pillar centre 1 m ahead
    m = s.compute(base, torch.zeros(1)).reshape(19, 13)
    assert m[16, 6] == pytest.approx(-1.0)  # x = 1.0, y = 0: a wall (clipped)
    assert m[:10].abs().max() < 1e-6  # nothing behind


# ---- noise ----

def noisy_sensor(sampler, n, generator=None, **noise):
    cfg = HeightNoiseCfg(**{"hold": False, "base_z": False, "gaussian": False, "spikes": False, **noise})
    return HeightMapSensor(HeightMapCfg(), sampler, n, "cpu", noise=cfg, dt=DT, generator=generator)


BASE = lambda n: torch.tensor([[0.0, 0.0, 0.3]]).repeat(n, 1)  # noqa: E731  flat ground reads 0


def test_gaussian_noise_std_and_clip(plane_sampler):
    s = noisy_sensor(plane_sampler, 512, torch.Generator().manual_seed(0), gaussian=True)
    m = s.update(BASE(512), torch.zeros(512))
    z = np.clip(np.random.default_rng(0).normal(0, 0.01, 2_000_000), -0.02, 0.02)
    assert m.std().item() == pytest.approx(z.std(), rel=0.02)
    assert m.abs().max().item() == pytest.approx(0.02)
    assert abs(m.mean().item()) < 2e-4


def test_spike_fraction_and_magnitude(plane_sampler):
    s = noisy_sensor(plane_sampler, 512, torch.Generator().manual_seed(1), spikes=True)
    m = s.update(BASE(512), torch.zeros(512))
    hit = m != 0
    assert hit.float().mean().item() == pytest.approx(0.05, abs=0.003)
    mag = m[hit].abs()
    assert mag.min() >= 0.1 - 1e-6 and mag.max() <= 0.5 + 1e-6
    assert mag.mean().item() == pytest.approx(0.3, abs=0.01)
    assert (m[hit] > 0).float().mean().item() == pytest.approx(0.5, abs=0.03)


def test_base_z_noise_is_per_env_and_uniform(plane_sampler):
    s = noisy_sensor(plane_sampler, 4096, torch.Generator().manual_seed(2), base_z=True)
    m = s.update(BASE(4096), torch.zeros(4096))
    assert torch.equal(m, m[:, :1].expand_as(m))  # one offset for the whole map
    dz = m[:, 0]
    assert dz.min() >= -0.05 and dz.max() <= 0.05
    assert dz.min() < -0.049 and dz.max() > 0.049
    assert dz.std().item() == pytest.approx(0.1 / math.sqrt(12), rel=0.05)


def test_noise_enters_before_the_clip(plane_sampler):
    s = noisy_sensor(plane_sampler, 8, torch.Generator().manual_seed(3), base_z=True, gaussian=True, spikes=True)
    high = torch.tensor([[0.0, 0.0, 3.0]]).repeat(8, 1)
    assert torch.equal(s.update(high, torch.zeros(8)), torch.ones(8, 247))


@pytest.mark.parametrize("stagger", [False, True])
def test_refresh_at_10hz_and_hold(plane_sampler, stagger):
    s = noisy_sensor(plane_sampler, 64, torch.Generator().manual_seed(4), hold=True, gaussian=True, stagger=stagger)
    assert s.period_steps == 5
    maps = torch.stack([s.update(BASE(64), torch.zeros(64)) for _ in range(21)])  # [T, N, P]
    changed = (maps[1:] != maps[:-1]).any(-1)  # [T-1, N]: a refresh at step k+1
    refresh = torch.cat([torch.ones(1, 64, dtype=torch.bool), changed])
    for e in range(64):
        steps = torch.nonzero(refresh[:, e]).flatten().tolist()
        assert steps[0] == 0
        assert all(b - a == 5 for a, b in zip(steps[1:], steps[2:]))
        assert steps[1] in range(1, 6)  # the first refresh after the spawn comes within one period
    phases = {torch.nonzero(refresh[1:, e]).flatten()[0].item() for e in range(64)}
    assert (len(phases) > 1) == stagger
    assert refresh.float().mean().item() == pytest.approx(1 / 5, abs=0.05)


def test_reset_refreshes_at_the_next_update(plane_sampler):
    s = noisy_sensor(plane_sampler, 4, torch.Generator().manual_seed(5), hold=True, gaussian=True, stagger=False)
    a = s.update(BASE(4), torch.zeros(4)).clone()
    b = s.update(BASE(4), torch.zeros(4)).clone()
    assert torch.equal(a, b)
    s.reset(torch.tensor([2]))
    c = s.update(BASE(4), torch.zeros(4))
    assert torch.equal(c[[0, 1, 3]], a[[0, 1, 3]]) and not torch.equal(c[2], a[2])


def test_noise_is_reproducible_with_a_generator(plane_sampler):
    def run(seed):
        s = noisy_sensor(plane_sampler, 16, torch.Generator().manual_seed(seed), hold=True, base_z=True, gaussian=True,
                         spikes=True)
        return torch.stack([s.update(BASE(16), torch.zeros(16)) for _ in range(6)])

    assert torch.equal(run(7), run(7))
    assert not torch.equal(run(7), run(8))


def test_noise_off_is_the_clean_map(every_type):
    s = HeightMapSensor(HeightMapCfg(), TerrainHeightSampler(every_type, "cpu"), 4, "cpu",
                        noise=HeightNoiseCfg(enabled=False))
    base, yaw = torch.tensor([[4.0, 12.0, 0.4]]).repeat(4, 1), torch.linspace(0, 3, 4)
    assert torch.equal(s.update(base, yaw), s.compute(base, yaw))
    noise = HeightNoise(HeightNoiseCfg(enabled=False), "cpu")
    z, g = torch.zeros(3), torch.ones(3, 5)
    assert noise.perturb(z, g)[0] is z and noise.perturb(z, g)[1] is g


# ---- perception failure ----

def test_switch_off_is_exactly_zero_and_back_on():
    f = PerceptionFailure(PerceptionFailureCfg(), 4, "cpu")
    maps = torch.randn(4, 247)
    t = torch.zeros(4)
    assert torch.equal(f.apply(maps, t), maps)
    f.set_available(torch.tensor([True, False, True, False]))
    out = f.apply(maps, t)
    assert torch.equal(out[[1, 3]], torch.zeros(2, 247)) and torch.equal(out[[0, 2]], maps[[0, 2]])
    assert f.available.tolist() == [True, False, True, False]
    f.set_available(torch.tensor([True]), env_ids=torch.tensor([1]))
    assert f.apply(maps, t)[1].equal(maps[1]) and f.apply(maps, t)[3].equal(torch.zeros(247))
    f.set_available(torch.ones(4, dtype=torch.bool))
    assert torch.equal(f.apply(maps, t), maps)


def test_schedule_from_time_turns_off_at_the_right_step():
    f = PerceptionFailure(PerceptionFailureCfg(mode="from_time", off_time_s=1.0), 3, "cpu")
    maps = torch.ones(3, 247)
    on = []
    for step in range(80):
        t = torch.full((3,), step * DT)
        on.append(bool(f.apply(maps, t).any(-1).all()))
        assert torch.equal(f.apply(maps, t).any(-1), f.available)
    assert on.index(False) == 50 and not any(on[50:]) and all(on[:50])


def test_random_schedule_fraction_and_start():
    cfg = PerceptionFailureCfg(mode="random", fraction=0.3, start_range_s=(2.0, 20.0), duration_s=1.0)
    f = PerceptionFailure(cfg, 4000, "cpu", generator=torch.Generator().manual_seed(0))
    failing = torch.isfinite(f.off_start)
    assert failing.float().mean().item() == pytest.approx(0.3, abs=0.03)
    start = f.off_start[failing]
    assert start.min() >= 2.0 and start.max() <= 10.0 + 10.0
    maps = torch.ones(4000, 8)
    steps = torch.arange(0, 1100)
    # an env is dark exactly from its start for duration_s
    e = torch.nonzero(failing).flatten()[0].item()
    dark = [not f.apply(maps, torch.full((4000,), s * DT))[e].any().item() for s in steps.tolist()]
    first, last = dark.index(True), len(dark) - 1 - dark[::-1].index(True)
    assert first == math.ceil(f.off_start[e].item() / DT - 1e-9)
    assert abs((last - first + 1) * DT - 1.0) <= DT + 1e-6
    before = f.off_start.clone()
    f.reset(torch.arange(4000), episode_length_s=5.0)
    assert not torch.equal(before, f.off_start)
    assert f.off_start[torch.isfinite(f.off_start)].max() <= 5.0
    with pytest.raises(ValueError):
        PerceptionFailure(PerceptionFailureCfg(mode="sometimes"), 2, "cpu")


def test_drop_beside_is_how_far_the_ground_falls_within_the_radius():
    from envs.heightmap import cross_offsets, drop_beside

    def gap_and_step(xy):  # a 1 m deep gap over 1.0 <= x < 1.35, a 0.13 m riser down at y = 2
        x, y = xy[..., 0], xy[..., 1]
        return torch.where((x >= 1.0) & (x < 1.35), -1.0, torch.where(y >= 2.0, -0.13, 0.0))

    xy = torch.tensor([[0.97, 0.0], [0.90, 0.0], [1.38, 0.0], [0.5, 1.97], [0.5, 2.5]])
    drop = drop_beside(gap_and_step, xy, cross_offsets(0.05))
    torch.testing.assert_close(drop, torch.tensor([1.0, 0.0, 1.0, 0.13, 0.0]))  # a rise beside a point is no drop


def test_rise_ahead_is_the_distance_to_the_first_face_high_enough():
    from envs.heightmap import rise_ahead

    def step_at_x1(xy):  # 0.05 m from x = 1, 0.15 m from x = 1.5
        return torch.where(xy[..., 0] >= 1.5, 0.15, torch.where(xy[..., 0] >= 1.0, 0.05, 0.0))

    xy = torch.tensor([[0.8, 0.0], [0.8, 3.0], [1.6, 0.0]])
    low = rise_ahead(step_at_x1, xy, rise=0.04, look=1.0, step=0.01)
    high = rise_ahead(step_at_x1, xy, rise=0.1, look=1.0, step=0.01)
    assert torch.allclose(low[:2], torch.tensor([0.2, 0.2]), atol=0.011) and torch.isnan(low[2])
    assert torch.allclose(high[:2], torch.tensor([0.7, 0.7]), atol=0.011) and torch.isnan(high[2])
    assert torch.isnan(rise_ahead(step_at_x1, xy[:1], rise=0.1, look=0.5, step=0.01)).all()  # beyond the search
