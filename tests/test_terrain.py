"""Terrain generator, MuJoCo representation, curriculum and picture (CPU, numpy + mujoco + torch)."""

import os

import mujoco
import numpy as np
import pytest
import torch

from configs import terrain as tc
from configs.terrain import STAGE1_MIX, STAGE2_MIX, TERRAIN_TYPES, TerrainCfg
from envs.terrain import Terrain, TerrainCurriculum, column_types, main

HS = TerrainCfg().horizontal_scale


def small(cfg: TerrainCfg, **kw) -> TerrainCfg:
    """Shrink an evaluation layout to one 8 m tile with a 1 m border (fast)."""
    for k, v in {**dict(num_rows=1, num_cols=1, border_size=1.0), **kw}.items():
        setattr(cfg, k, v)
    return cfg


def profile(terrain: Terrain, row: int = 0, col: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Heights along +x from the tile centre and their distances from it."""
    th = terrain.tile_heights(row, col)
    kc = terrain.tile_cells // 2
    return np.arange(th.shape[0] - kc) * terrain.horizontal_scale, th[kc:, kc].astype(np.float64)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts, ends - starts))


@pytest.fixture(scope="module")
def every_type() -> Terrain:
    """Three difficulty rows, one column per type."""
    return Terrain(TerrainCfg(mix={k: 1.0 for k in TERRAIN_TYPES}, num_rows=3, num_cols=len(TERRAIN_TYPES), border_size=2.0))


# ---- geometry measured from the heights ----

@pytest.mark.parametrize("direction", ["up", "down"])
@pytest.mark.parametrize("width,height", [(0.31, 0.13), (0.25, 0.02), (0.28, 0.15)])
def test_stairs_rise_and_run(direction, width, height):
    t = Terrain(small(tc.stairs(width=width, height=height, direction=direction)))
    x, h = profile(t)
    jumps = np.flatnonzero(np.abs(np.diff(h)) > height / 2)
    rises = np.diff(h)[jumps]
    sign = 1.0 if direction == "up" else -1.0
    assert np.allclose(rises, sign * height, atol=1e-5)
    params = t.tile(0, 0).params
    assert len(jumps) == params["num_steps"] >= 8
    edges = x[jumps + 1]
    assert abs(edges[0] - t.cfg.platform_size / 2) <= HS + 1e-6
    treads = np.diff(edges)
    assert np.all(np.abs(treads - width) <= HS + 1e-6)
    assert abs(treads.mean() - width) < 0.01
    assert params["step_height"] == pytest.approx(height) and params["step_width"] == pytest.approx(width)


def riser_runs(terrain: Terrain, y: float, x0: float, x1: float, rise: float) -> np.ndarray:
    """Horizontal run of every riser along +x at world y, measured by MuJoCo's own ground: downward mj_ray hits every
    1 mm; a riser's run is the stretch whose hit height lies strictly between the two treads it joins (0 for a
    vertical face: the hits jump from one tread to the next)."""
    spec = mujoco.MjSpec()
    terrain.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # places the geoms
    xs = np.arange(x0, x1, 0.001)
    z = np.empty_like(xs)
    geomid = np.zeros(1, dtype=np.int32)
    for k, x in enumerate(xs):
        z[k] = 50.0 - mujoco.mj_ray(m, d, np.array([x, y, 50.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
    level = np.round(z / rise)  # tread index where the hit is within 2 mm of a tread
    on_tread = np.abs(z - level * rise) < 0.002
    idx = np.flatnonzero(on_tread)  # tread samples; a riser lies between two of them on different treads
    change = np.flatnonzero(np.diff(level[idx]) != 0)
    return (idx[change + 1] - idx[change] - 1) * 0.001


@pytest.mark.parametrize("boxes", [True, False])
@pytest.mark.parametrize("layout", ["straight", "pyramid"])
def test_risers_are_vertical(layout, boxes):
    """Real stairs have vertical risers: box geoms make them exactly vertical; the hfield alone (terrain.boxes=False)
    makes each a one-cell ramp, 2 cm at 0.02 m cells (at 5 cm cells a 0.13 m riser was a 69-degree ramp)."""
    cfg = tc.stairs(height=0.13)
    cfg.stairs_layout, cfg.boxes = layout, boxes
    t = Terrain(small(cfg, num_rows=2))
    y = t.tile_origins[0, 0, 1] + 0.0103  # off the cells' shared edges
    run = riser_runs(t, y, t.tile_origins[0, 0, 0] + 0.5, t.tile_origins[0, 0, 0] + 3.9, 0.13)
    assert len(run) >= 8  # the risers of the first flight
    assert run.max() <= (0.0015 if boxes else 0.021), f"riser runs {run} m"
    if not boxes:
        assert run.min() >= 0.005  # the test sees a ramp where there is one


def test_a_box_face_at_a_tile_seam_is_vertical():
    """A box that starts at a tile seam is a vertical face, as inside a tile: before the seams were sealed, the
    hfield cell in front of it rose to the box top (a 2 cm, 82-degree ramp), and the discrete course's hind-foot
    stalls gathered there. Every fifth seam sample where the ground steps up >= 5 cm along +x: a +x mj_ray 5 cm above
    the lower side, from inside the last cell before the seam, hits a box within 1 mm of the seam."""
    t = Terrain(small(tc.discrete(), num_rows=2, num_cols=2))
    b, T = t.border_cells, t.tile_cells
    ia, ib = b + T - 1, b + T  # the last sample of row 0, the first of row 1
    spec = mujoco.MjSpec()
    t.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    seam_x = t.origin_xy[0] + ib * HS
    geomid = np.zeros(1, dtype=np.int32)
    faces = np.flatnonzero(t.heights[ib] - t.heights[ia] >= 0.05)
    assert len(faces) >= 20  # the seed's boxes give the test faces to look at
    for j in faces[::5]:
        y = t.origin_xy[1] + j * HS + 0.0033  # off the cells' shared edges
        start = np.array([seam_x - 0.015, y, t.heights[ia, j] + 0.05])
        dist = mujoco.mj_ray(m, d, start, np.array([1.0, 0.0, 0.0]), None, 1, -1, geomid)
        assert "box" in m.geom(geomid[0]).name and abs(dist - 0.015) < 0.001, \
            f"y={y:.3f}: hit {m.geom(geomid[0]).name} at {dist - 0.015:+.4f} m from the seam"


@pytest.mark.parametrize("direction,sign", [("up", 1.0), ("down", -1.0)])
def test_protocol_stairs_only_climb_or_only_descend(direction, sign):
    """The course does what its name says for the 20 m a 1000-step run at 1 m/s covers (pyramid tiles made a 20 m
    "down" run climb as much as it descended)."""
    t = Terrain(tc.stairs(direction=direction, num_cols=1))
    x0, y0 = t.tile_origins[0, 0, :2]
    x = x0 + np.arange(-1.0, 24.0, 0.01)
    h = sign * t.height_at(np.stack([x, np.full_like(x, y0 + 0.003)], axis=-1))
    assert np.all(np.diff(h) >= -1e-6), "the course turns back"
    steps = np.round(h[-1] / 0.13)
    assert steps >= (24.0 - 1.0) / 0.31 - 2  # one riser per tread, all the way


def test_protocol_discrete_is_sixteen_courses():
    """Robots spawn in row 0 and walk +x, so a column is a course: with 5 columns the 64-robot protocol measured 5
    courses (one lane failed 10 of its 13 robots, another none). Every lane's 20 m ahead is its own."""
    t = Terrain(tc.discrete())
    assert t.num_cols >= 16
    x0, y0 = t.tile_origins[0, :, 0], t.tile_origins[0, :, 1]
    ahead = np.arange(0.0, 20.0, 0.05)
    profiles = [t.height_at(np.stack([x + ahead, np.full_like(ahead, y)], axis=-1)) for x, y in zip(x0, y0)]
    assert len({np.round(p, 4).tobytes() for p in profiles}) == t.num_cols
    assert all(p.max() >= 0.15 - 1e-6 for p in profiles)  # every course meets the tallest boxes
    assert t.tile_origins.shape[0] * t.cfg.tile_size - x0[0] >= 20.0  # the rows hold the 20 m of a run


def test_straight_stairs_share_no_grid_with_other_types():
    with pytest.raises(ValueError, match="straight"):
        Terrain(TerrainCfg(mix={"stairs_up": 0.5, "slope": 0.5}, num_rows=1, num_cols=2, stairs_layout="straight"))


@pytest.mark.parametrize("width", [0.15, 0.30, 0.45])
def test_gap_width_and_depth(width):
    t = Terrain(small(tc.gap(width)))
    x, h = profile(t)
    gaps = runs(h < -t.cfg.gap_depth / 2)
    params = t.tile(0, 0).params
    assert len(gaps) == len(params["rings"]) >= 2
    for (start, n), inner in zip(gaps, params["rings"]):
        assert abs(n * HS - width) <= HS + 1e-6
        assert abs(x[start] - inner) <= HS + 1e-6
    assert h.min() == pytest.approx(-t.cfg.gap_depth)
    assert np.all(h[h > -t.cfg.gap_depth / 2] == 0.0)


@pytest.mark.parametrize("kind,sign", [("pit", -1.0), ("highland", 1.0)])
@pytest.mark.parametrize("depth", [0.10, 0.40])
def test_pit_and_highland_depth(kind, sign, depth):
    t = Terrain(small(getattr(tc, kind)(depth)))
    x, h = profile(t)
    band = runs(np.abs(h) > depth / 2)
    assert len(band) == 1
    start, n = band[0]
    assert np.allclose(h[start:start + n], sign * depth)
    assert abs(n * HS - t.cfg.pit_width) <= HS + 1e-6
    assert abs(x[start] - (t.cfg.platform_size / 2 + t.cfg.pit_offset)) <= HS + 1e-6


@pytest.mark.parametrize("size,distance", [(0.4, 1.6), (0.5, 1.5), (0.6, 1.4)])
def test_pillar_size_and_spacing(size, distance):
    t = Terrain(small(tc.pillars(size, distance), pillar_jitter=0.0))
    th = t.tile_heights(0, 0)
    high = th > t.cfg.pillar_height / 2
    assert np.allclose(th[high], t.cfg.pillar_height)
    for axis in (0, 1):
        bands = runs(high.any(axis=1 - axis))
        assert len(bands) >= 4
        assert all(abs(n * HS - size) <= HS + 1e-6 for _, n in bands)
        centres = np.array([s + n / 2 for s, n in bands]) * HS
        assert np.all(np.abs(np.diff(centres) - distance) <= HS + 1e-6)
    half = t.cfg.platform_size / 2
    kc = t.tile_cells // 2
    pad = int(round(half / HS))
    assert not high[kc - pad:kc + pad + 1, kc - pad:kc + pad + 1].any()  # spawn platform clear


def test_jittered_pillars_are_where_the_tile_says():
    t = Terrain(small(tc.pillars(0.5, 1.5), pillar_jitter=0.15))
    th = t.tile_heights(0, 0)
    params = t.tile(0, 0).params
    local = (np.arange(t.tile_cells) - t.tile_cells / 2) * HS
    expected = np.zeros_like(th, dtype=bool)
    for cx, cy in params["centres"]:
        inx = (local >= cx - 0.25) & (local < cx + 0.25)
        iny = (local >= cy - 0.25) & (local < cy + 0.25)
        expected |= inx[:, None] & iny[None, :]
    assert np.array_equal(th > 0.5, expected)
    offsets = np.array(params["centres"]) / 1.5
    assert np.abs(offsets - np.round(offsets)).max() > 0.01  # really jittered


@pytest.mark.parametrize("grade", [0.1, 0.3])
def test_slope_grade(grade):
    t = Terrain(small(tc.slope(grade)))
    x, h = profile(t)
    ramp = (x > t.cfg.platform_size / 2 + HS) & (x < t.cfg.tile_size / 2 - t.cfg.edge_margin - HS)
    assert np.allclose(np.diff(h)[ramp[:-1]] / HS, grade, atol=1e-3)
    assert h[-1] == pytest.approx(0.0, abs=1e-6)  # the rim meets the neighbours at 0


def test_discrete_obstacle_heights():
    t = Terrain(small(tc.discrete(max_height=0.15)))
    th = t.tile_heights(0, 0).astype(np.float64)
    levels = np.unique(np.round(th, 6))
    assert set(levels) == {0.0, 0.075, 0.15}  # raised boxes at top / 2 and top on the ground
    assert len(t.boxes) >= t.tile(0, 0).params["num_boxes"]  # boxes cut by the platform come in pieces


def test_rough_slope_columns():
    cfg = TerrainCfg(mix={"slope": 1.0}, num_rows=2, num_cols=4, border_size=1.0)
    t = Terrain(cfg)
    params = [t.tile(1, c).params for c in range(4)]
    assert [p["direction"] for p in params] == ["up", "down", "up", "down"]
    assert [p["roughness"] > 0 for p in params] == [False, False, True, True]
    assert t.tile_origins[1, 0, 2] < 0 < t.tile_origins[1, 1, 2]  # valley centre, summit centre


def test_every_tile_has_a_flat_spawn_platform(every_type):
    t = every_type
    half = int(round(t.cfg.platform_size / 2 / HS))
    kc = t.tile_cells // 2
    for r in range(t.num_rows):
        for c in range(t.num_cols):
            th = t.tile_heights(r, c)[kc - half:kc + half + 1, kc - half:kc + half + 1]
            origin = t.tile_origins[r, c]
            assert np.allclose(th, origin[2], atol=1e-6), t.tile(r, c).type_name
            assert origin[:2] == pytest.approx([(r + 0.5) * 8.0, (c + 0.5) * 8.0])


def test_tile_metadata_follows_the_difficulty(every_type):
    t = every_type
    assert t.tile_names[0] == list(TERRAIN_TYPES)
    assert np.array_equal(t.tile_type_ids, np.tile(np.arange(len(TERRAIN_TYPES)), (3, 1)))
    assert list(t.tile_difficulty[:, 0]) == [0.0, 0.5, 1.0]
    col = {n: i for i, n in enumerate(TERRAIN_TYPES)}
    p = lambda r, n: t.tile(r, col[n]).params  # noqa: E731
    assert [p(r, "stairs_up")["step_height"] for r in range(3)] == pytest.approx([0.02, 0.085, 0.15])
    assert [p(r, "gap")["width"] for r in range(3)] == pytest.approx([0.15, 0.30, 0.45])
    assert [p(r, "pit")["depth"] for r in range(3)] == pytest.approx([0.10, 0.275, 0.45])
    assert [p(r, "pillars")["size"] for r in range(3)] == pytest.approx([0.4, 0.5, 0.6])
    assert [p(r, "pillars")["distance"] for r in range(3)] == pytest.approx([1.6, 1.5, 1.4])
    assert [p(r, "slope")["grade"] for r in range(3)] == pytest.approx([0.0, 0.2, 0.4])
    assert [p(r, "discrete")["max_height"] for r in range(3)] == pytest.approx([0.03, 0.105, 0.18])
    tile = t.tile(2, col["gap"])
    assert (tile.type_name, tile.type_id, tile.difficulty) == ("gap", col["gap"], 1.0)


def test_stage_mixes_give_the_paper_proportions():
    def counts(mix, n):
        names = column_types(mix, n)
        assert len(names) == n
        return {k: names.count(k) for k in mix}

    assert counts(STAGE1_MIX, 20) == {"slope": 6, "stairs_up": 6, "stairs_down": 6, "discrete": 2}
    assert counts(STAGE2_MIX, 20) == {"slope": 2, "stairs_up": 6, "stairs_down": 6, "pit": 1, "highland": 1, "gap": 2,
                                      "pillars": 2}
    for mix in (STAGE1_MIX, STAGE2_MIX):
        for n in (7, 10, 13, 40):
            for k, share in counts(mix, n).items():
                assert abs(share - mix[k] * n) < 1.0
    t = Terrain(TerrainCfg(mix=dict(STAGE2_MIX), tile_size=2.0, num_rows=2, num_cols=20, border_size=0.5, platform_size=1.0))
    names = t.tile_names
    assert names[0] == names[1] == column_types(STAGE2_MIX, 20)
    with pytest.raises(ValueError):
        column_types({"lava": 1.0}, 4)


def test_generation_is_deterministic_given_the_seed():
    cfg = TerrainCfg(mix={"discrete": 1.0, "pillars": 1.0}, num_rows=2, num_cols=2, border_size=1.0)
    a, b = Terrain(cfg), Terrain(cfg)
    assert np.array_equal(a.heights, b.heights)
    c = Terrain(cfg, seed=1)
    assert not np.array_equal(a.heights, c.heights)


def test_training_default_grid_size():
    t = Terrain(tc.stage2())
    assert t.heights.dtype == np.float32
    assert t.heights.shape == (2 * 500 + 4000 + 1, 2 * 500 + 8000 + 1)  # 0.02 m cells
    assert t.origin_xy == pytest.approx([-10.0, -10.0])
    assert t.tile_origins.shape == (10, 20, 3)


# ---- MuJoCo representation ----

def compile_with(terrain: Terrain) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    terrain.add_to_spec(spec)
    return spec.compile()


def test_add_to_spec_hfield_blocks_match_heights(every_type):
    """Every block reproduces its part of the heights; together the blocks tile the grid, neighbours sharing edges."""
    spec = mujoco.MjSpec()
    names = [n for n in every_type.add_to_spec(spec) if "_box" not in n]
    m = spec.compile()
    nx, ny = every_type.heights.shape
    cells = round(every_type.cfg.hfield_block_size / HS)
    assert len(names) == m.nhfield == -(-(nx - 1) // cells) * -(-(ny - 1) // cells) > 1
    covered = np.zeros((nx, ny), dtype=int)
    for name in names:
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        assert g >= 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_HFIELD
        assert (m.geom_contype[g], m.geom_conaffinity[g], m.geom_group[g], m.geom_bodyid[g]) == (1, 1, 0, 0)
        assert m.geom_friction[g][0] == pytest.approx(every_type.cfg.friction)
        hf = m.geom_dataid[g]
        bx, by, size = m.hfield_ncol[hf], m.hfield_nrow[hf], m.hfield_size[hf]
        assert 2 * size[0] == pytest.approx((bx - 1) * HS) and bx - 1 <= cells and by - 1 <= cells
        i, j = np.round((m.geom_pos[g][:2] - size[:2] - every_type.origin_xy) / HS).astype(int)
        data = m.hfield_data[m.hfield_adr[hf]: m.hfield_adr[hf] + bx * by].reshape(by, bx).T
        assert np.allclose(m.geom_pos[g][2] + size[2] * data, every_type.hfield_heights[i:i + bx, j:j + by], atol=1e-5)
        covered[i:i + bx, j:j + by] += 1
    assert covered.min() >= 1  # no sample left out; shared edges are counted twice


def test_mujoco_ground_is_the_heights_away_from_edges(every_type):
    """Boxes on the hfield make the ground `heights` says: a downward ray hits it at every point whose 3 x 3 cm
    neighbourhood is level (boxes and hfield differ only within a cell of a face, where the heights ramp)."""
    spec = mujoco.MjSpec()
    every_type.add_to_spec(spec)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    n_box = sum(m.geom_type == mujoco.mjtGeom.mjGEOM_BOX)
    assert n_box == len(every_type.boxes) > 0
    pts = np.random.default_rng(0).uniform([0, 0], [3 * 8.0, 8.0 * len(TERRAIN_TYPES)], (4000, 2))
    ring = np.array([[dx, dy] for dx in (-0.03, 0, 0.03) for dy in (-0.03, 0, 0.03)])
    around = every_type.height_at((pts[:, None] + ring).reshape(-1, 2)).reshape(len(pts), -1)
    level = pts[np.ptp(around, axis=1) < 1e-6]
    assert len(level) > 2000
    geomid = np.zeros(1, dtype=np.int32)
    z = [50.0 - mujoco.mj_ray(m, d, np.array([x, y, 50.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
         for x, y in level]
    np.testing.assert_allclose(z, every_type.height_at(level), atol=1e-4)


def test_the_hfield_under_boxes_stays_out_of_a_foots_reach(every_type):
    """Under a box tile the hfield is the bare ground where there are no boxes, and elsewhere HIDDEN_DEPTH below the
    box tops, except where it rises to the tile's edge at HIDDEN_SLOPE (its steep faces are what boxes replace)."""
    from envs.terrain import HIDDEN_DEPTH, HIDDEN_SLOPE

    T, reach = every_type.tile_cells, HIDDEN_DEPTH / HIDDEN_SLOPE
    edge = np.minimum(np.arange(T), T - np.arange(T)) * HS
    inner = np.minimum(edge[:, None], edge[None, :]) >= reach + 2 * HS
    checked = 0
    for r in range(every_type.num_rows):
        for c in range(every_type.num_cols):
            if every_type.tile(r, c).type_name in ("flat", "slope"):
                assert np.array_equal(every_type.tile_heights(r, c), _hfield_block(every_type, r, c))
                continue
            h, hf = every_type.tile_heights(r, c), _hfield_block(every_type, r, c)
            bare = h == h.min()
            assert np.array_equal(hf[bare], h[bare])
            assert np.all(hf <= h + 1e-6)
            covered = ~bare & inner
            # 2 cells from any bare cell the boxes' hfield may still climb out of the floor (eroded edge)
            assert np.all(hf[covered] <= np.maximum(h[covered] - HIDDEN_DEPTH, h.min()) + 1e-6)
            checked += covered.sum()
    assert checked > 0


def _hfield_block(terrain: Terrain, r: int, c: int) -> np.ndarray:
    T, b = terrain.tile_cells, terrain.border_cells
    return terrain.hfield_heights[b + r * T: b + (r + 1) * T, b + c * T: b + (c + 1) * T]


def warp_vs_c_deepest_contact(terrain: Terrain, rng: np.random.Generator, trials: int = 25) -> float:
    """Foot spheres pressed up to 2 cm into the ground anywhere on the grid, risers included: the largest amount by
    which MuJoCo-Warp's deepest contact is deeper than C MuJoCo's for the same state."""
    import mujoco_warp as mjw

    spec = mujoco.MjSpec()
    terrain.add_to_spec(spec)
    for k in range(8):
        body = spec.worldbody.add_body(name=f"foot{k}")
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.022, 0, 0], contype=1, conaffinity=1, mass=0.1)
    m = spec.compile()
    d = mujoco.MjData(m)
    mw = mjw.put_model(m)
    (x0, y0), (x1, y1) = terrain.origin_xy + 2.0, terrain.origin_xy + (np.array(terrain.heights.shape) - 1) * HS - 2.0
    gaps = []
    for _ in range(trials):
        xy = rng.uniform([x0, y0], [x1, y1], (8, 2))
        q = d.qpos.reshape(8, 7)
        q[:] = 0.0
        q[:, :2], q[:, 2], q[:, 3] = xy, terrain.height_at(xy) + 0.022 - rng.uniform(0.0, 0.02, 8), 1.0
        mujoco.mj_forward(m, d)
        c_deepest = min([c.dist for c in d.contact[:d.ncon]], default=0.0)
        dw = mjw.put_data(m, d, nworld=1, nconmax=128, njmax=512)
        mjw.forward(mw, dw)
        n = int(dw.nacon.numpy()[0])
        gaps.append(c_deepest - (dw.contact.dist.numpy()[:n].min() if n else 0.0))
    return max(gaps)


def test_stair_contacts_agree_with_c_mujoco():
    """On box stairs MuJoCo-Warp's contacts are C MuJoCo's. On the hfield (terrain.boxes=False) a foot touching a 2 cm
    riser ramp got a contact as deep as the riser (0.13 m, normal up or down) where C MuJoCo gave 2 cm sideways."""
    rng = np.random.default_rng(0)
    assert warp_vs_c_deepest_contact(Terrain(tc.stairs(height=0.13, num_rows=2, num_cols=2)), rng) < 0.005
    assert warp_vs_c_deepest_contact(Terrain(TerrainCfg(**{**vars(tc.stairs(height=0.13, num_rows=2, num_cols=2)),
                                                           "boxes": False})), rng) > 0.05


def test_plane_terrain():
    t = Terrain(tc.flat(num_rows=2, num_cols=3))
    m = compile_with(t)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    assert t.add_to_spec(mujoco.MjSpec()) == ["terrain"]
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and m.nhfield == 0
    assert not t.heights.any() and not t.tile_origins[..., 2].any()
    assert t.height_at(np.array([[3.0, 4.0], [-100.0, 50.0]])) == pytest.approx([0.0, 0.0])
    assert t.tile_names == [["flat"] * 3] * 2


# ---- curriculum ----

@pytest.fixture()
def curriculum(every_type):
    g = torch.Generator().manual_seed(0)
    return TerrainCurriculum(every_type, 900, "cpu", generator=g)


def test_curriculum_initial_levels_and_columns(every_type):
    cfg = TerrainCfg(mix={"stairs_up": 1.0}, tile_size=4.0, num_rows=8, num_cols=3, border_size=0.5, platform_size=1.0,
                     max_init_level=2)
    t = Terrain(cfg)
    cur = TerrainCurriculum(t, 3000, "cpu", generator=torch.Generator().manual_seed(1))
    assert set(cur.levels.tolist()) == {0, 1, 2}
    assert torch.bincount(cur.cols).tolist() == [1000, 1000, 1000]
    o = cur.env_origins()
    assert torch.allclose(o, torch.as_tensor(t.tile_origins, dtype=torch.float32)[cur.levels, cur.cols])
    assert torch.allclose(cur.origins(torch.tensor([3]), torch.tensor([2])),
                          torch.tensor([[3.5 * 4.0, 2.5 * 4.0, t.tile_origins[3, 2, 2]]], dtype=torch.float32))
    assert (o[:, 2] < 0).all()  # stairs up: the spawn platform sits at the bottom


def test_curriculum_moves_up_down_and_wraps(curriculum):
    cur, half = curriculum, 8.0 / 2
    ids = torch.arange(6)
    cur.levels[ids] = torch.tensor([0, 1, 1, 2, 2, 0])
    walked = torch.tensor([half + 0.1, half + 0.1, 0.5, 3.0, half + 0.1, 0.1])
    commanded = torch.tensor([10.0, 10.0, 10.0, 4.0, 10.0, 10.0])
    origins = cur.update(ids, walked, commanded)
    # up, up, down (0.5 < 5), stay (3 >= 2), past the top -> random row, down clamped at 0
    assert cur.levels[:4].tolist() == [1, 2, 0, 2]
    assert 0 <= cur.levels[4] < cur.num_rows
    assert cur.levels[5] == 0
    assert torch.allclose(origins, cur.origins(cur.levels[ids], cur.cols[ids]))
    assert cur.levels[6:].max() <= 2  # untouched envs keep their rows
    shares = cur.take_move_shares()  # 6 episodes: 3 promoted (one past the top), 2 demoted (one clamped at 0)
    assert shares["promoted_share"].item() == pytest.approx(3 / 6)
    assert shares["demoted_share"].item() == pytest.approx(2 / 6)
    assert cur.take_move_shares()["promoted_share"].item() == 0.0  # counted once


def test_curriculum_past_the_top_is_random(curriculum):
    cur = curriculum
    ids = torch.arange(cur.num_envs)
    cur.levels[:] = cur.num_rows - 1
    cur.update(ids, torch.full((cur.num_envs,), 5.0), torch.full((cur.num_envs,), 5.0))
    counts = torch.bincount(cur.levels, minlength=cur.num_rows)
    assert (counts > cur.num_envs / cur.num_rows / 2).all()
    assert cur.mean_level().item() == pytest.approx(cur.levels.float().mean().item())


def test_curriculum_mean_level_by_type_follows_each_types_envs(curriculum):
    cur = curriculum
    names = cur.terrain.tile_names[0]
    env_type = [names[c] for c in cur.cols.tolist()]
    cur.levels[:] = torch.tensor([TERRAIN_TYPES.index(t) % cur.num_rows for t in env_type])  # level = f(type)
    cur.levels[0] = (cur.levels[0] + 1) % cur.num_rows  # one env off its type's level moves only its type's mean
    by_type = cur.mean_level_by_type()
    assert sorted(by_type) == sorted(set(env_type))
    for name, mean in by_type.items():
        expected = torch.tensor([float(lv) for lv, t in zip(cur.levels.tolist(), env_type) if t == name]).mean()
        assert mean.item() == pytest.approx(expected.item())
    assert by_type[env_type[0]].item() != pytest.approx(TERRAIN_TYPES.index(env_type[0]) % cur.num_rows)


def test_curriculum_off_keeps_levels():
    t = Terrain(tc.gap(0.3, num_rows=3, num_cols=2))
    cur = TerrainCurriculum(t, 50, "cpu", generator=torch.Generator().manual_seed(0))
    before = cur.levels.clone()
    cur.update(torch.arange(50), torch.full((50,), 100.0), torch.full((50,), 1.0))
    assert torch.equal(before, cur.levels)


# ---- picture ----

def test_cli_picture(tmp_path):
    out = tmp_path / "t.png"
    main(["--stage", "2", "--out", str(out), "--rows", "2", "--cols", "7", "--tile-size", "4"])
    assert out.stat().st_size > 10_000
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_shipped_picture_is_small():
    path = os.path.join(os.path.dirname(__file__), "..", "docs", "terrain_stage2.png")
    assert 10_000 < os.path.getsize(path) < 300_000


def test_a_windowed_hfield_is_the_same_ground_inside_the_window():
    """The video's model keeps only the ground around the robot: inside the window, MuJoCo's heights are unchanged."""
    t = Terrain(small(tc.stairs(height=0.13), num_rows=2))
    models = []
    for window in (None, (3.0, 9.0, 2.5, 6.5)):
        spec = mujoco.MjSpec()
        t.add_to_spec(spec, window=window)
        m = spec.compile()
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        models.append((m, d))
    assert models[1][0].hfield_data.size < models[0][0].hfield_data.size / 2
    geomid = np.zeros(1, dtype=np.int32)
    for x, y in np.random.default_rng(0).uniform([3.5, 3.0], [8.5, 6.0], (50, 2)) + 0.0013:
        z = [50.0 - mujoco.mj_ray(m, d, np.array([x, y, 50.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
             for m, d in models]
        assert z[0] == pytest.approx(z[1], abs=1e-5)
    with pytest.raises(ValueError, match="fewer than 2 x 2 samples"):
        t.add_to_spec(mujoco.MjSpec(), window=(100.0, 101.0, 100.0, 101.0))
