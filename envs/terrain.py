"""Tile-grid terrain: generator (numpy, seeded), MuJoCo heightfield blocks and box geoms, curriculum, picture.

World layout: tile (row r, col c) spans x in [r L, (r+1) L], y in [c L, (c+1) L] (L = tile size);
rows are difficulty levels, columns are terrain types. `heights[i, j]` is the ground height at
world (origin_xy[0] + i h, origin_xy[1] + j h) with h = horizontal_scale; a flat border of
height 0 surrounds the grid. Between samples the ground is MuJoCo's triangulation: each cell is
cut along its diagonal from (i, j) to (i + 1, j + 1).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np
import torch

from configs.terrain import TERRAIN_TYPES, TerrainCfg, stage1, stage2

TYPE_IDS = {name: i for i, name in enumerate(TERRAIN_TYPES)}


def _lerp(pair: tuple[float, float], t: float) -> float:
    return float(pair[0] + (pair[1] - pair[0]) * t)


# ---- tile builders: (x, y) tile-centred coordinates [T, T] -> heights (rim at 0), parameters ----

@dataclass
class _TileCtx:
    x: np.ndarray
    y: np.ndarray
    cheb: np.ndarray  # max(|x|, |y|): the pyramid tiles are functions of it; the platform is cheb <= half_platform
    difficulty: float
    rng: np.random.Generator
    cfg: TerrainCfg
    variant: int  # index of this column among the columns of its type
    row: int = 0  # the tile's row: a straight flight goes on from the rows before it

    @property
    def half_platform(self) -> float:
        return self.cfg.platform_size / 2

    @property
    def rim(self) -> float:
        return self.cfg.tile_size / 2 - self.cfg.edge_margin


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> list[float]:
    """A box geom in tile-centred metres, as its extent (x0, x1, y0, y1, z0, z1)."""
    return [x0, x1, y0, y1, z0, z1]


def _frame(inner: float, outer: float, z0: float, z1: float) -> list[list[float]]:
    """The square annulus inner < max(|x|, |y|) <= outer as 4 boxes: two full-height x strips, two y strips between."""
    return [_box(-outer, -inner, -outer, outer, z0, z1), _box(inner, outer, -outer, outer, z0, z1),
            _box(-inner, inner, -outer, -inner, z0, z1), _box(-inner, inner, inner, outer, z0, z1)]


def _outside_square(b: list[float], half: float) -> list[list[float]]:
    """Box b minus the square |x|, |y| < half (the spawn platform): up to 4 boxes."""
    x0, x1, y0, y1, z0, z1 = b
    if x1 <= -half or x0 >= half or y1 <= -half or y0 >= half:
        return [b]
    pieces = [_box(x0, -half, y0, y1, z0, z1), _box(half, x1, y0, y1, z0, z1),
              _box(max(x0, -half), min(x1, half), y0, -half, z0, z1), _box(max(x0, -half), min(x1, half), half, y1, z0, z1)]
    return [p for p in pieces if p[1] > p[0] + 1e-9 and p[3] > p[2] + 1e-9]


def _flat(t: _TileCtx):
    return np.zeros_like(t.x), {}


def _bumps(t: _TileCtx, amplitude: float) -> np.ndarray:
    """Uniform random heights on a coarse grid, bilinear in between (legged_gym's rough terrain)."""
    n = int(math.ceil(t.cfg.tile_size / t.cfg.slope_roughness_scale)) + 2
    coarse = t.rng.uniform(-amplitude, amplitude, size=(n, n))
    u = (t.x + t.cfg.tile_size / 2) / t.cfg.slope_roughness_scale
    v = (t.y + t.cfg.tile_size / 2) / t.cfg.slope_roughness_scale
    i, j = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - i, v - j
    return ((1 - fu) * (1 - fv) * coarse[i, j] + fu * (1 - fv) * coarse[i + 1, j]
            + (1 - fu) * fv * coarse[i, j + 1] + fu * fv * coarse[i + 1, j + 1])


def _slope(t: _TileCtx):
    grade = _lerp(t.cfg.slope_grade, t.difficulty)
    up = t.variant % 2 == 0  # columns alternate: walk up out of a valley, walk down off a summit
    rough = t.cfg.slope_roughness > 0 and (t.variant // 2) % 2 == 1  # every second pair of columns is rough
    span = t.rim - t.half_platform
    run = np.clip(t.cheb - t.half_platform, 0.0, span)
    h = (1.0 if up else -1.0) * grade * (run - span)
    if rough:
        ring = (t.cheb > t.half_platform) & (t.cheb < t.rim)
        h = h + np.where(ring, _bumps(t, t.cfg.slope_roughness), 0.0)
    return h, {"grade": grade, "direction": "up" if up else "down", "roughness": t.cfg.slope_roughness if rough else 0.0}


def _stairs(t: _TileCtx, up: bool):
    rise = _lerp(t.cfg.step_height, t.difficulty)
    run = float(t.rng.uniform(*t.cfg.step_width))
    half = t.cfg.tile_size / 2
    if t.cfg.stairs_layout == "straight":
        # step m covers x in (half_platform + (m-1) run, half_platform + m run] ahead of the row-0 tile centre, through
        # every row: the flight never turns back, so a course climbs (or descends) all the way
        shift = t.row * t.cfg.tile_size - t.half_platform
        n = np.clip(np.ceil((t.x + shift) / run - 1e-9), 0, None)
        n_steps = int(n.max()) if t.row == 0 else 0  # risers in the spawn tile: its "first flight"
        h = (1.0 if up else -1.0) * n * rise
        floor = float(h.min())
        boxes = []  # one box per step across the tile, from the tile's lowest tread up
        for m in range(int(n.min()), int(n.max()) + 1):
            top = (1.0 if up else -1.0) * m * rise
            x0, x1 = max(-half, (m - 1) * run - shift), min(half, m * run - shift)
            if top > floor + 1e-9 and x1 > x0:
                boxes.append(_box(-half if m == 0 else x0, x1, -half, half, floor, top))
        return h, {"step_height": rise, "step_width": run, "num_steps": n_steps, "layout": "straight"}, boxes
    n_steps = int(math.floor((t.rim - t.half_platform) / run + 1e-9))
    # step m covers cheb in (half_platform + (m-1) run, half_platform + m run]; the platform is step 0
    n = np.clip(np.ceil((t.cheb - t.half_platform) / run - 1e-9), 0, n_steps)
    h = (n - n_steps) * rise if up else (n_steps - n) * rise
    if up:  # a sunken pyramid: the ground at step >= m is a square annulus, stacked as slabs from the platform up
        boxes = [b for m in range(1, n_steps + 1) for b in
                 _frame(t.half_platform + (m - 1) * run, half, (m - 1 - n_steps) * rise, (m - n_steps) * rise)]
    else:  # a mound: the ground at step <= m is a square, stacked as slabs from the rim up
        boxes = [_box(-(e := t.half_platform + m * run), e, -e, e, (n_steps - m - 1) * rise, (n_steps - m) * rise)
                 for m in range(n_steps)]
    return h, {"step_height": rise, "step_width": run, "num_steps": n_steps, "layout": "pyramid"}, boxes


def _discrete(t: _TileCtx):
    """Random boxes standing on the ground at top/2 or top (legged_gym's sizes and density); where two overlap the
    higher wins, as for the box geoms. Only raised boxes: a sunken one would need the ground around it built of boxes
    too (DESIGN.md, "Box terrain")."""
    top = _lerp(t.cfg.discrete_height, t.difficulty)
    n_boxes = max(1, int(round(t.cfg.discrete_density * t.cfg.tile_size ** 2)))
    h = np.zeros_like(t.x)
    half = t.cfg.tile_size / 2
    boxes = []
    for _ in range(n_boxes):
        sx, sy = t.rng.uniform(*t.cfg.discrete_size, size=2)
        cx, cy = t.rng.uniform(-half, half, size=2)
        height = float(t.rng.choice([top / 2, top]))
        inside = (np.abs(t.x - cx) < sx / 2) & (np.abs(t.y - cy) < sy / 2) & (t.cheb > t.half_platform)
        h[inside] = np.maximum(h[inside], height)
        b = _box(max(-half, cx - sx / 2), min(half, cx + sx / 2), max(-half, cy - sy / 2), min(half, cy + sy / 2), 0.0, height)
        boxes += _outside_square(b, t.half_platform)
    return h, {"max_height": top, "num_boxes": n_boxes}, boxes


def _band(t: _TileCtx, sign: float, key: str):
    depth = _lerp(t.cfg.pit_depth, t.difficulty)
    inner = t.half_platform + t.cfg.pit_offset
    outer = min(inner + t.cfg.pit_width, t.rim)
    h = np.where((t.cheb > inner) & (t.cheb <= outer), sign * depth, 0.0)
    half = t.cfg.tile_size / 2
    if sign > 0:  # a raised band on the ground
        boxes = _frame(inner, outer, 0.0, depth)
    else:  # a trench: the ground inside and outside it stands on the trench floor
        boxes = [_box(-inner, inner, -inner, inner, -depth, 0.0)] + _frame(outer, half, -depth, 0.0)
    return h, {key: depth, "inner": inner, "outer": outer}, boxes


def _gap(t: _TileCtx):
    width = _lerp(t.cfg.gap_width, t.difficulty)
    rings = []
    inner = t.half_platform
    while inner + width <= t.rim + 1e-9:
        rings.append(inner)
        inner += t.cfg.gap_spacing
    h = np.zeros_like(t.x)
    for r in rings:
        h[(t.cheb > r) & (t.cheb <= r + width)] = -t.cfg.gap_depth
    # the ground between the gaps stands on their floor: the platform, then an annulus after each gap
    z0, half = -t.cfg.gap_depth, t.cfg.tile_size / 2
    edges = [r + width for r in rings] + [half]
    boxes = [_box(-rings[0], rings[0], -rings[0], rings[0], z0, 0.0)] if rings else []
    for a, b in zip(edges[:-1], rings[1:] + [half]):
        boxes += _frame(a, b, z0, 0.0) if b > a + 1e-9 else []
    return h, {"width": width, "depth": t.cfg.gap_depth, "rings": rings}, boxes


def _pillars(t: _TileCtx):
    size = _lerp(t.cfg.pillar_size, t.difficulty)
    dist = _lerp(t.cfg.pillar_distance, t.difficulty)
    jit = t.cfg.pillar_jitter
    m = int(math.floor(t.cfg.tile_size / 2 / dist))
    lattice = np.arange(-m, m + 1) * dist
    cx, cy = (a.ravel() for a in np.meshgrid(lattice, lattice, indexing="ij"))
    cheb = np.maximum(np.abs(cx), np.abs(cy))
    # keep the platform clear and the rim flat whatever the jitter
    keep = (cheb - size / 2 - jit >= t.half_platform - 1e-9) & (cheb + size / 2 + jit <= t.rim + 1e-9)
    cx, cy = cx[keep], cy[keep]
    if jit > 0:
        cx = cx + t.rng.uniform(-jit, jit, size=cx.shape)
        cy = cy + t.rng.uniform(-jit, jit, size=cy.shape)
    h = np.zeros_like(t.x)
    for px, py in zip(cx, cy):
        h[(t.x >= px - size / 2) & (t.x < px + size / 2) & (t.y >= py - size / 2) & (t.y < py + size / 2)] = t.cfg.pillar_height
    centres = [(float(a), float(b)) for a, b in zip(cx, cy)]
    boxes = [_box(px - size / 2, px + size / 2, py - size / 2, py + size / 2, 0.0, t.cfg.pillar_height) for px, py in centres]
    return h, {"size": size, "distance": dist, "height": t.cfg.pillar_height, "centres": centres}, boxes


# a builder returns the tile's heights, its parameters and, for the box-shaped types, the boxes that are that ground
# above its lowest point (the hfield under them is flat there: MuJoCo-Warp's hfield has no vertical faces)
_BUILDERS: dict[str, Callable[[_TileCtx], tuple]] = {
    "flat": _flat,
    "slope": _slope,
    "stairs_up": lambda t: _stairs(t, up=True),
    "stairs_down": lambda t: _stairs(t, up=False),
    "discrete": _discrete,
    "pit": lambda t: _band(t, -1.0, "depth"),
    "highland": lambda t: _band(t, 1.0, "height"),
    "gap": _gap,
    "pillars": _pillars,
}
assert set(_BUILDERS) == set(TERRAIN_TYPES)


HIDDEN_DEPTH = 0.05  # m the hfield stays below a box tile's box tops, away from the tile's edge
HIDDEN_SLOPE = 1.0  # rise per run of the hfield's descent from the tile edge under the boxes


def _under_boxes(h: np.ndarray, hs: float) -> np.ndarray:
    """The hfield of a box tile [T, T]: its lowest ground where that is bare, else HIDDEN_DEPTH below the boxes' tops,
    eroded by 2 cells so no hfield face pokes out of a box's side, and rising gently (HIDDEN_SLOPE) to the true heights
    at the tile's edge, where the neighbour's hfield meets it: no steep hfield face lies within reach of a foot."""
    floor, cells = float(h.min()), h.shape[0]
    eroded = h
    for axis in (0, 1):  # a 5 x 5 minimum filter (separable), clamped at the tile's edge
        padded = np.concatenate([eroded.take([0, 0], axis), eroded, eroded.take([-1, -1], axis)], axis)
        eroded = np.min([padded.take(range(k, k + cells), axis) for k in range(5)], axis=0)
    k = np.arange(cells)
    edge = np.minimum(k, cells - k) * hs  # m to the nearest sample of a neighbouring tile
    d = np.minimum(edge[:, None], edge[None, :])
    return np.clip(np.maximum(eroded - HIDDEN_DEPTH, h - HIDDEN_SLOPE * d), floor, h).astype(h.dtype)


def _seal_seams(hf: np.ndarray, boxed: np.ndarray, floors: np.ndarray, b: int, T: int) -> None:
    """Lower a box tile's edge samples to the lower side of each tile seam (not below its floor), in place. A box that
    starts at a seam stands on its tile's first sample, so that sample is the box top, and the hfield cell before
    the seam rose to it: a one-cell ramp (2 cm, 82 degrees at 0.15 m) in front of the box's vertical face. Hind feet
    stalled there 17 times in 50 failures of the discrete course (DESIGN.md, "Vertical risers"). The box covers
    the lowered sample, so nothing else shows."""
    for axis in (0, 1):  # seams between rows (across x), then between columns (across y)
        tiles_boxed, tiles_floor = (boxed, floors) if axis == 0 else (boxed.T, floors.T)  # [tiles across, along]
        pad = (b, hf.shape[1 - axis] - b - tiles_boxed.shape[1] * T)  # the border along the seam is not a tile
        for k in range(1, tiles_boxed.shape[0]):
            ia, ib = b + k * T - 1, b + k * T  # the last sample of tile k - 1, the first of tile k
            lo = np.minimum(hf.take(ia, axis), hf.take(ib, axis))
            for tile, i in ((k - 1, ia), (k, ib)):
                on_box = np.pad(np.repeat(tiles_boxed[tile], T), pad)
                floor = np.pad(np.repeat(tiles_floor[tile], T), pad)
                line = hf[i] if axis == 0 else hf[:, i]  # a view: written in place
                line[on_box] = np.maximum(lo, floor)[on_box]


def column_types(mix: dict[str, float], num_cols: int) -> list[str]:
    """Columns per type by largest remainder (counts within 1 of share x num_cols), in mix order."""
    names = [k for k, v in mix.items() if v > 0]
    unknown = [k for k in names if k not in TYPE_IDS]
    if unknown or not names:
        raise ValueError(f"terrain mix {mix} has unknown or no types; valid: {', '.join(TERRAIN_TYPES)}")
    total = sum(mix[k] for k in names)
    quotas = [mix[k] / total * num_cols for k in names]
    counts = [int(math.floor(q)) for q in quotas]
    by_remainder = sorted(range(len(names)), key=lambda i: (-(quotas[i] - counts[i]), i))
    for i in by_remainder[: num_cols - sum(counts)]:
        counts[i] += 1
    return [k for k, n in zip(names, counts) for _ in range(n)]


@dataclass(frozen=True)
class Tile:
    row: int
    col: int
    type_id: int
    type_name: str
    difficulty: float
    params: dict
    origin: tuple[float, float, float]  # spawn point: tile centre, z = platform height


class Terrain:
    """The generated grid (`heights`, metres) and its per-tile metadata."""

    def __init__(self, cfg: TerrainCfg, seed: int | None = None):
        """seed, when given, replaces cfg.seed (the env passes its own)."""
        if cfg.type not in ("heightfield", "plane"):
            raise ValueError(f"terrain type must be 'heightfield' or 'plane', got {cfg.type!r}")
        if cfg.stairs_layout not in ("pyramid", "straight"):
            raise ValueError(f"terrain.stairs_layout must be 'pyramid' or 'straight', got {cfg.stairs_layout!r}")
        others = [k for k, v in cfg.mix.items() if v > 0 and k not in ("stairs_up", "stairs_down")]
        if cfg.stairs_layout == "straight" and others:
            raise ValueError(f"a straight flight runs through every row, so it cannot share a grid with {others} "
                             "(fix: terrain.stairs_layout='pyramid', or a mix of stairs only)")
        self.cfg = cfg
        self.is_plane = cfg.type == "plane"
        self.seed = cfg.seed if seed is None else int(seed)
        hs = self.horizontal_scale = float(cfg.horizontal_scale)
        self.tile_cells = int(round(cfg.tile_size / hs))
        if abs(self.tile_cells * hs - cfg.tile_size) > 1e-6:
            raise ValueError(f"tile_size {cfg.tile_size} must be a multiple of horizontal_scale {hs}")
        self.border_cells = int(round(cfg.border_size / hs))
        self.origin_xy = np.array([-self.border_cells * hs, -self.border_cells * hs])
        rows, cols, T, b = cfg.num_rows, cfg.num_cols, self.tile_cells, self.border_cells
        self.heights = np.zeros((2 * b + rows * T + 1, 2 * b + cols * T + 1), dtype=np.float32)
        col_names = ["flat"] * cols if self.is_plane else column_types(cfg.mix, cols)
        self.tile_type_ids = np.array([[TYPE_IDS[n] for n in col_names]] * rows, dtype=np.int64)
        self.tile_difficulty = np.zeros((rows, cols))
        self.tile_params: list[list[dict]] = [[{} for _ in range(cols)] for _ in range(rows)]
        self.tile_origins = np.zeros((rows, cols, 3))
        # what MuJoCo gets: the hfield's samples (a box tile's block flat at its lowest point) and the box geoms
        self.hfield_heights = self.heights
        box_list: list[np.ndarray] = []
        boxed, floors = np.zeros((rows, cols), dtype=bool), np.zeros((rows, cols))
        local = (np.arange(T) - T / 2) * hs  # integer offsets keep the tile exactly symmetric
        x, y = np.meshgrid(local, local, indexing="ij")
        cheb = np.round(np.maximum(np.abs(x), np.abs(y)), 9)
        for c, name in enumerate(col_names):
            variant = col_names[:c].count(name)
            for r in range(rows):
                diff = cfg.difficulty if cfg.difficulty is not None else (r / (rows - 1) if rows > 1 else 1.0)
                self.tile_difficulty[r, c] = diff
                if not self.is_plane:
                    ctx = _TileCtx(x, y, cheb, diff, np.random.default_rng([self.seed, r, c]), cfg, variant, r)
                    h, params, *boxes = _BUILDERS[name](ctx)
                    block = (slice(b + r * T, b + (r + 1) * T), slice(b + c * T, b + (c + 1) * T))
                    self.heights[block] = h
                    self.tile_params[r][c] = params
                    if cfg.boxes and boxes:
                        if self.hfield_heights is self.heights:
                            self.hfield_heights = self.heights.copy()
                        self.hfield_heights[block] = _under_boxes(h, hs)
                        boxed[r, c], floors[r, c] = True, float(h.min())
                        to_world = [(r + 0.5) * cfg.tile_size] * 2 + [(c + 0.5) * cfg.tile_size] * 2 + [0.0, 0.0]
                        box_list.append(np.asarray(boxes[0], dtype=np.float64).reshape(-1, 6) + to_world)
                centre = np.array([(r + 0.5) * cfg.tile_size, (c + 0.5) * cfg.tile_size])
                self.tile_origins[r, c] = (*centre, float(self.height_at(centre)))
        if boxed.any():
            _seal_seams(self.hfield_heights, boxed, floors, b, T)
        # [K, 6] world extents (x0, x1, y0, y1, z0, z1) of the box geoms
        self.boxes = np.concatenate(box_list) if box_list else np.zeros((0, 6))

    @property
    def num_rows(self) -> int:
        return self.cfg.num_rows

    @property
    def num_cols(self) -> int:
        return self.cfg.num_cols

    @property
    def tile_names(self) -> list[list[str]]:
        return [[TERRAIN_TYPES[i] for i in row] for row in self.tile_type_ids]

    def tile(self, row: int, col: int) -> Tile:
        return Tile(row, col, int(self.tile_type_ids[row, col]), TERRAIN_TYPES[self.tile_type_ids[row, col]],
                    float(self.tile_difficulty[row, col]), self.tile_params[row][col],
                    tuple(float(v) for v in self.tile_origins[row, col]))

    def tile_heights(self, row: int, col: int) -> np.ndarray:
        """The tile's [T, T] block of `heights`; element [k, l] is at (k - T/2, l - T/2) h from the tile centre."""
        T, b = self.tile_cells, self.border_cells
        return self.heights[b + row * T: b + (row + 1) * T, b + col * T: b + (col + 1) * T]

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground height under world points xy [..., 2] on MuJoCo's triangulation; off the grid: the edge (border) height."""
        xy = np.asarray(xy, dtype=np.float64)
        nx, ny = self.heights.shape
        u = np.clip((xy[..., 0] - self.origin_xy[0]) / self.horizontal_scale, 0, nx - 1)
        v = np.clip((xy[..., 1] - self.origin_xy[1]) / self.horizontal_scale, 0, ny - 1)
        i = np.minimum(np.floor(u).astype(np.int64), nx - 2)
        j = np.minimum(np.floor(v).astype(np.int64), ny - 2)
        fu, fv = u - i, v - j
        H = self.heights
        h00, h10, h01, h11 = H[i, j], H[i + 1, j], H[i, j + 1], H[i + 1, j + 1]
        return np.where(fu >= fv, h00 + fu * (h10 - h00) + fv * (h11 - h10), h00 + fv * (h01 - h00) + fu * (h11 - h01))

    def add_to_spec(self, spec: mujoco.MjSpec, name: str = "terrain",
                    window: tuple[float, float, float, float] | None = None) -> list[str]:
        """Add the ground as static geoms and return their names: a plane `name`, or hfield blocks of at most
        `hfield_block_size` metres a side (geom and asset `name_<bx>_<by>`, neighbours sharing their edge samples);
        `window` (x0, x1, y0, y1) in world metres keeps only the samples inside it (a picture's model: a software
        renderer draws every cell of a 0.02 m grid each frame)."""
        common = dict(contype=1, conaffinity=1, group=0, friction=[self.cfg.friction, 0.005, 0.0001],
                      rgba=[0.55, 0.6, 0.65, 1.0])
        if self.is_plane:
            spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0], **common)
            return [name]
        hs, (nx, ny) = self.horizontal_scale, self.heights.shape
        i0, i1, j0, j1 = 0, nx, 0, ny
        if window is not None:
            i0, j0 = (max(0, int(np.floor((w - o) / hs))) for w, o in zip(window[0::2], self.origin_xy))
            i1, j1 = (min(n, int(np.ceil((w - o) / hs)) + 1) for w, o, n in zip(window[1::2], self.origin_xy, (nx, ny)))
            if i1 - i0 < 2 or j1 - j0 < 2:
                raise ValueError(f"terrain window {window} holds fewer than 2 x 2 samples of the grid")
        # MuJoCo-Warp's hfield narrowphase works in the hfield's frame: on one 60 m field of 0.02 m cells it gave
        # metre-deep contacts that blew robots up, on 16 m blocks none (DESIGN.md, "Hfield blocks")
        cells = max(1, int(round(self.cfg.hfield_block_size / hs)))
        names = []
        for bx, a in enumerate(range(i0, i1 - 1, cells)):
            for by, b in enumerate(range(j0, j1 - 1, cells)):
                block = self.hfield_heights[a:min(a + cells, i1 - 1) + 1, b:min(b + cells, j1 - 1) + 1]
                names.append(self._add_block(spec, f"{name}_{bx}_{by}", block, self.origin_xy + np.array([a, b]) * hs,
                                             common))
        x0, y0 = self.origin_xy + np.array([i0, j0]) * hs
        x1, y1 = self.origin_xy + np.array([i1 - 1, j1 - 1]) * hs
        boxes = self.boxes
        boxes = boxes[(boxes[:, 1] > x0) & (boxes[:, 0] < x1) & (boxes[:, 3] > y0) & (boxes[:, 2] < y1)]
        for k, (bx0, bx1, by0, by1, bz0, bz1) in enumerate(boxes):
            spec.worldbody.add_geom(name=f"{name}_box{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                    size=[(bx1 - bx0) / 2, (by1 - by0) / 2, (bz1 - bz0) / 2],
                                    pos=[(bx0 + bx1) / 2, (by0 + by1) / 2, (bz0 + bz1) / 2], **common)
            names.append(f"{name}_box{k}")
        return names

    def _add_block(self, spec: mujoco.MjSpec, name: str, heights: np.ndarray, origin: np.ndarray, common: dict) -> str:
        """One hfield asset and geom over `heights` [x, y] whose first sample sits at world xy `origin`."""
        nx, ny = heights.shape
        lo, hi = float(heights.min()), float(heights.max())
        z_range = hi - lo if hi - lo > 1e-6 else 1e-3  # MuJoCo needs a positive elevation size
        # MuJoCo rows run along y, columns along x; data in [0, 1] is scaled by size[2]
        data = ((heights.T - lo) / z_range).astype(np.float32)
        rx, ry = (nx - 1) * self.horizontal_scale / 2, (ny - 1) * self.horizontal_scale / 2
        spec.add_hfield(name=name, nrow=ny, ncol=nx, size=[rx, ry, z_range, self.cfg.base_thickness], userdata=data.ravel())
        spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=name,
                                pos=[origin[0] + rx, origin[1] + ry, lo], **common)
        return name


class TerrainCurriculum:
    """Per-env tile (level = row, column = type) with legged_gym's promotion rule, in torch."""

    def __init__(self, terrain: Terrain, num_envs: int, device: str | torch.device, generator: torch.Generator | None = None):
        self.terrain, self.num_envs, self.device = terrain, num_envs, torch.device(device)
        self.generator = generator
        self.num_rows, self.num_cols = terrain.num_rows, terrain.num_cols
        self.enabled = terrain.cfg.curriculum
        self.tile_origins = torch.as_tensor(terrain.tile_origins, dtype=torch.float32, device=self.device)
        top = min(terrain.cfg.max_init_level, self.num_rows - 1) if self.enabled else self.num_rows - 1
        self.levels = self._randint(top + 1, num_envs)
        # types spread evenly over the envs (legged_gym)
        self.cols = torch.div(torch.arange(num_envs, device=self.device) * self.num_cols, num_envs, rounding_mode="floor")
        self.moves = torch.zeros(3, device=self.device)  # episodes ended, promoted, demoted since `take_move_shares`
        # which type each env trains on, one-hot [N, K] over the K types in the grid (per-type mean levels)
        col_types = terrain.tile_type_ids[0]
        self.type_names = [TERRAIN_TYPES[i] for i in sorted(set(col_types.tolist()))]
        env_type = torch.as_tensor(col_types, device=self.device)[self.cols]
        type_ids = torch.tensor([TYPE_IDS[n] for n in self.type_names], device=self.device)
        self._type_onehot = (env_type[:, None] == type_ids[None, :]).float()
        self._type_counts = self._type_onehot.sum(dim=0).clamp(min=1.0)

    def _randint(self, high: int, n: int) -> torch.Tensor:
        return torch.randint(0, high, (n,), device=self.device, generator=self.generator)

    def origins(self, levels: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        """Spawn points [..., 3] at the centres of tiles (levels, cols); z = platform height."""
        return self.tile_origins[levels, cols]

    def env_origins(self, env_ids: torch.Tensor | None = None) -> torch.Tensor:
        """Spawn points [K, 3] of the envs' current tiles (all envs when env_ids is None)."""
        if env_ids is None:
            return self.origins(self.levels, self.cols)
        return self.origins(self.levels[env_ids], self.cols[env_ids])

    def update(self, env_ids: torch.Tensor, distance_walked: torch.Tensor, commanded_distance: torch.Tensor) -> torch.Tensor:
        """Promote envs that walked past half a tile, demote those under half the commanded distance; returns their origins."""
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[env_ids] = True
        walked = torch.zeros(self.num_envs, device=self.device)
        commanded = torch.zeros(self.num_envs, device=self.device)
        walked[env_ids], commanded[env_ids] = distance_walked, commanded_distance
        return self.update_masked(mask, walked, commanded)[env_ids]

    def update_masked(self, mask: torch.Tensor, distance_walked: torch.Tensor, commanded_distance: torch.Tensor) -> torch.Tensor:
        """As `update` for a boolean mask [N] and per-env distances [N] (no host read); returns every env's origin."""
        if self.enabled:
            up = distance_walked > self.terrain.cfg.tile_size / 2
            down = (distance_walked < 0.5 * commanded_distance) & ~up
            levels = self.levels + up.long() - down.long()
            levels = torch.where(levels >= self.num_rows, self._randint(self.num_rows, self.num_envs), levels.clamp(min=0))
            self.levels = torch.where(mask, levels, self.levels)
            self.moves += torch.stack([mask.sum(), (up & mask).sum(), (down & mask).sum()]).float()
        return self.origins(self.levels, self.cols)

    def take_move_shares(self) -> dict[str, torch.Tensor]:
        """Shares of the episodes ended since the last call that were promoted / demoted (device scalars); resets
        the counts."""
        ended, promoted, demoted = self.moves.unbind()
        shares = {"promoted_share": promoted / ended.clamp(min=1.0), "demoted_share": demoted / ended.clamp(min=1.0)}
        self.moves = torch.zeros_like(self.moves)
        return shares

    def mean_level(self) -> torch.Tensor:
        return self.levels.float().mean()

    def mean_level_by_type(self) -> dict[str, torch.Tensor]:
        """Mean level of the envs on each terrain type (device scalars): the mean hides a type that lags."""
        means = (self.levels.float() @ self._type_onehot) / self._type_counts
        return dict(zip(self.type_names, means.unbind()))


def draw(terrain: Terrain, out: str, footprint_xy: np.ndarray | None = None, zoom: tuple[int, int] | None = None, max_px: int = 800) -> None:
    """Top view coloured by height with tile types labelled; a zoom on one tile shows the height-map footprint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg, L = terrain.cfg, terrain.cfg.tile_size
    step = max(1, int(math.ceil(max(terrain.heights.shape) / max_px)))
    H = terrain.heights[::step, ::step]
    ext = [terrain.origin_xy[1], terrain.origin_xy[1] + (terrain.heights.shape[1] - 1) * terrain.horizontal_scale,
           terrain.origin_xy[0], terrain.origin_xy[0] + (terrain.heights.shape[0] - 1) * terrain.horizontal_scale]
    lim = max(0.5, float(np.percentile(np.abs(terrain.heights), 99.5)))
    fig, (ax, az) = plt.subplots(1, 2, figsize=(15, 5.6), gridspec_kw={"width_ratios": [2.6, 1]})
    im = ax.imshow(H, origin="lower", extent=ext, cmap="terrain", vmin=-lim, vmax=lim, interpolation="nearest")
    for r in range(cfg.num_rows + 1):
        ax.axhline(r * L, color="k", lw=0.3)
    for c in range(cfg.num_cols + 1):
        ax.axvline(c * L, color="k", lw=0.3)
    names = terrain.tile_names[0]
    ax.set_xticks([(c + 0.5) * L for c in range(cfg.num_cols)], [n.replace("_", "\n") for n in names], fontsize=7)
    ax.set_yticks([(r + 0.5) * L for r in range(cfg.num_rows)], [f"{d:.2f}" for d in terrain.tile_difficulty[:, 0]], fontsize=7)
    ax.set_xlabel("columns (terrain type), world y")
    ax.set_ylabel("rows (difficulty), world x")
    fig.colorbar(im, ax=ax, fraction=0.025, label="height [m]")
    r, c = zoom if zoom is not None else (cfg.num_rows - 1, cfg.num_cols - 1)
    tile = terrain.tile(r, c)
    ax.add_patch(matplotlib.patches.Rectangle((c * L, r * L), L, L, fill=False, ec="red", lw=1.2))
    th = terrain.tile_heights(r, c)
    az.imshow(th, origin="lower", extent=[c * L, (c + 1) * L, r * L, (r + 1) * L], cmap="terrain", vmin=-lim, vmax=lim,
              interpolation="nearest")
    if footprint_xy is not None:
        az.scatter(footprint_xy[:, 1], footprint_xy[:, 0], s=3, c="red", label="height-map points")
        az.legend(loc="lower left", fontsize=7)
    az.set_title(f"row {r}, col {c}: {tile.type_name}, difficulty {tile.difficulty:.2f}", fontsize=9)
    az.set_xlabel("world y [m]")
    az.set_ylabel("world x [m]")
    fig.suptitle(f"terrain: {cfg.num_rows} x {cfg.num_cols} tiles of {L:g} m, {terrain.horizontal_scale:g} m cells")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    from configs.terrain import HeightMapCfg
    from envs.heightmap import HeightMapSensor, TerrainHeightSampler

    p = argparse.ArgumentParser(description="Draw the training terrain grid from above.")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--out", default="terrain.png")
    p.add_argument("--rows", type=int, default=None)
    p.add_argument("--cols", type=int, default=None)
    p.add_argument("--tile-size", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    cfg = stage1() if a.stage == 1 else stage2()
    cfg.seed = a.seed
    for key, val in (("num_rows", a.rows), ("num_cols", a.cols), ("tile_size", a.tile_size)):
        if val is not None:
            setattr(cfg, key, val)
    terrain = Terrain(cfg)
    # the footprint on the hardest tile of the most perception-dependent type present
    names = terrain.tile_names[0]
    col = next((names.index(n) for n in ("pillars", "gap", "pit", "stairs_up") if n in names), cfg.num_cols - 1)
    row = cfg.num_rows - 1
    sensor = HeightMapSensor(HeightMapCfg(), TerrainHeightSampler(terrain, "cpu"), 1, "cpu")
    base = torch.tensor([[*terrain.tile_origins[row, col, :2], terrain.tile_origins[row, col, 2] + 0.3]], dtype=torch.float32)
    pts = sensor.points_world(base, torch.tensor([0.6]))[0].numpy()
    draw(terrain, a.out, footprint_xy=pts, zoom=(row, col))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
