"""Straight box courses along +x for robots side by side in lanes along y: what a robot walking +x from the
protocol's spawn (the tile centre, x = 0) meets, with vertical faces (boxes), as the env's box tiles (envs/terrain.py).

Parameters come from the play / eval layouts (mbc_rl.rollout.play_terrain -> configs.terrain). Every box stands on
the floor plane at FLOOR_Z (the gaps' depth), so a gap is the floor showing through. Spawn platform: x in
[-3, platform_size / 2], top 0 (stairs_down: the top of the flight).
- stairs       one flight that only climbs: step m covers x in (1 + (m-1) tread, 1 + m tread], top m rise.
- stairs_down  the same flight descending to 0, then flat ground.
- gap / pit    the protocol's rings as a straight walk through row-0, 1, 2 ... tiles (tile centres every
               tile_size m) crosses them: each tile has them at +-(ring .. ring + width) about its centre.
- pillars      per lane (width 2 x distance) the pillars of the tiles' lattice with |y offset| <= distance / 2 about
               the lane centre, the env's keep rule (platform clear, rim flat) and jitter.
- discrete     per lane, blocks of x length U(discrete_size) and two y halves split at U(0.3, 0.7) of the lane,
               each with a top from {0 (half of them: legged_gym covers about half a tile), +-h, +-h/2}.
- flat         a plane at 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

COURSES = ("stairs", "stairs_down", "discrete", "flat", "gap", "pit", "pillars")
FLOOR_Z = -1.0  # m: the floor every box stands on; a gap's depth (configs.terrain gap_depth)
BACK = -3.0  # m: where the spawn platform starts (the map looks 0.6 m back)
LANE = 2.0  # m between lane centres, except pillars (two lattice pitches)
MARGIN = 2.0  # m of ground beyond the outer lanes: a robot's map (+-0.6 m) never looks off the course


@dataclass
class Course:
    name: str
    boxes: np.ndarray  # [M, 5]: x0, x1, y0, y1, top (m); each box spans z in [FLOOR_Z, top]
    lane_width: float
    num_lanes: int
    spawn_z: float  # top of the spawn platform
    friction: float
    params: dict

    def lane_y(self, lane: int) -> float:
        return lane * self.lane_width

    def lanes_boxes(self, first: int, last: int) -> np.ndarray:
        """The boxes within MARGIN of lanes first .. last - 1 (a worker's scene holds only those: the same ground
        under and beside its robots whichever way the lanes are split over workers)."""
        lo, hi = self.lane_y(first) - self.lane_width / 2 - MARGIN, self.lane_y(last - 1) + self.lane_width / 2 + MARGIN
        b = self.boxes
        return b[(b[:, 3] > lo - 1e-9) & (b[:, 2] < hi + 1e-9)] if len(b) else b

    def add_to_spec(self, spec: mujoco.MjSpec, first: int, last: int) -> None:
        common = dict(contype=1, conaffinity=1, group=0, friction=[self.friction, 0.005, 0.0001])
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                                pos=[0, 0, 0.0 if self.name == "flat" else FLOOR_Z], rgba=[0.4, 0.45, 0.5, 1], **common)
        for i, (x0, x1, y0, y1, top) in enumerate(self.lanes_boxes(first, last)):
            half = [(x1 - x0) / 2, (y1 - y0) / 2, (top - FLOOR_Z) / 2]
            spec.worldbody.add_geom(name=f"course_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                                    pos=[(x0 + x1) / 2, (y0 + y1) / 2, (top + FLOOR_Z) / 2],
                                    rgba=[0.55, 0.6, 0.65, 1], **common)


def _across(x0: float, x1: float, top: float, y0: float, y1: float) -> list:
    return [x0, x1, y0, y1, top]


def build(name: str, cfg, num_lanes: int, length: float = 24.0, seed: int = 0) -> Course:
    """The course `name` for `num_lanes` lanes, `length` m of it ahead of the platform edge; cfg: the layout's
    TerrainCfg (mbc_rl.rollout.play_terrain(name))."""
    if name not in COURSES:
        raise ValueError(f"unknown course {name!r}; choose from {', '.join(COURSES)}")
    if num_lanes < 1:
        raise ValueError(f"num_lanes must be >= 1, got {num_lanes}")
    rng = np.random.default_rng([seed, COURSES.index(name)])
    lane = 2 * cfg.pillar_distance[0] if name == "pillars" else LANE
    y0, y1 = -lane / 2 - MARGIN, (num_lanes - 0.5) * lane + MARGIN  # the ground's width, margins included
    edge = cfg.platform_size / 2
    end = edge + length
    boxes, spawn_z, params = [], 0.0, {}
    if name in ("stairs", "stairs_down"):
        rise, tread = cfg.step_height[0], cfg.step_width[0]
        n = int(math.ceil(length / tread))
        up = name == "stairs"
        top = lambda m: m * rise if up else (n - m) * rise  # noqa: E731
        spawn_z = top(0)
        boxes.append(_across(BACK, edge, spawn_z, y0, y1))
        boxes += [_across(edge + (m - 1) * tread, edge + m * tread, top(m), y0, y1) for m in range(1, n + 1)]
        boxes.append(_across(edge + n * tread, edge + n * tread + 3.0, top(n), y0, y1))  # a landing past the end
        params = {"step_height": rise, "step_width": tread, "num_steps": n}
    elif name in ("gap", "pit"):
        if name == "gap":
            w, rings = cfg.gap_width[0], []
            r = edge
            while r + w <= cfg.tile_size / 2 - cfg.edge_margin + 1e-9:
                rings.append((r, r + w))
                r += cfg.gap_spacing
            bottom, params = None, {"width": w, "rings": [a for a, _ in rings]}
        else:
            inner = edge + cfg.pit_offset
            outer = min(inner + cfg.pit_width, cfg.tile_size / 2 - cfg.edge_margin)
            rings, bottom, params = [(inner, outer)], -cfg.pit_depth[0], {"depth": cfg.pit_depth[0], "inner": inner,
                                                                          "outer": outer}
        holes = []
        for c in np.arange(0.0, end + cfg.tile_size, cfg.tile_size):  # tile centres along the walk
            for a, b in rings:
                holes += [(c + a, c + b), (c - b, c - a)]
        holes = sorted((a, b) for a, b in holes if a >= edge - 1e-9 and a < end)
        x = BACK
        for a, b in holes:
            boxes.append(_across(x, a, 0.0, y0, y1))
            if bottom is not None:
                boxes.append(_across(a, b, bottom, y0, y1))
            x = b
        boxes.append(_across(x, end + 3.0, 0.0, y0, y1))
        params["holes"] = [list(h) for h in holes]
    elif name == "pillars":
        size, dist, jit, tall = cfg.pillar_size[0], cfg.pillar_distance[0], cfg.pillar_jitter, cfg.pillar_height
        half_p, rim = edge, cfg.tile_size / 2 - cfg.edge_margin
        m = int(math.floor(cfg.tile_size / 2 / dist))
        offsets = np.arange(-m, m + 1) * dist
        boxes.append(_across(BACK, end + 3.0, 0.0, y0, y1))  # the ground the pillars stand on
        for lane_i in range(num_lanes):
            ys = [-dist, 0.0] if lane_i < num_lanes - 1 else [-dist, 0.0, dist]  # +dist is the next lane's -dist
            for c in np.arange(0.0, end + cfg.tile_size, cfg.tile_size):
                for ox in offsets:
                    for oy in ys:
                        cheb = max(abs(ox), abs(oy))
                        if cheb - size / 2 - jit < half_p - 1e-9 or cheb + size / 2 + jit > rim + 1e-9:
                            continue
                        px, py = c + ox + rng.uniform(-jit, jit), lane_i * lane + oy + rng.uniform(-jit, jit)
                        if px - size / 2 < edge or px > end:
                            continue
                        boxes.append([px - size / 2, px + size / 2, py - size / 2, py + size / 2, tall])
        params = {"size": size, "distance": dist, "height": tall, "jitter": jit}
    elif name == "discrete":
        h, (lo, hi) = cfg.discrete_height[0], cfg.discrete_size
        tops = np.array([-h, -h / 2, h / 2, h])
        boxes.append(_across(BACK, edge, 0.0, y0, y1))
        for a, b in ((y0, y0 + MARGIN), (y1 - MARGIN, y1)):  # flat margins beside the outer lanes
            boxes.append(_across(edge, end + 2.0, 0.0, a, b))
        for lane_i in range(num_lanes):
            ly0, ly1 = lane_i * lane - lane / 2, lane_i * lane + lane / 2
            x = edge
            while x < end + 2.0:
                dx = rng.uniform(lo, hi)
                split = ly0 + rng.uniform(0.3, 0.7) * lane
                for a, b in ((ly0, split), (split, ly1)):
                    top = 0.0 if rng.random() < 0.5 else float(rng.choice(tops))
                    boxes.append([x, x + dx, a, b, top])
                x += dx
        params = {"max_height": h, "block_length": [lo, hi]}
    return Course(name, np.asarray(boxes, np.float64).reshape(-1, 5), lane, num_lanes, spawn_z, cfg.friction, params)
