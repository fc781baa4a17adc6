"""The height map in C MuJoCo: controller.json's grid ray-cast with mj_multiRay, its noise and 10 Hz hold.

mj_multiRay casts all rays of one call from one point, so each robot's rays start RAY_HEIGHT m above its map's
centre and aim at the grid points at z = 0: within r / RAY_HEIGHT of vertical (1e-4 rad at the grid's corners), so a
point reads the step it lies over unless it is within 0.13 m x 1e-4 = 13 um of a riser. The rays see geom group 0
(the terrain: scene.hide_robots_from_rays moves robot geoms out of it). No hit (off the course) reads as far below.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mbc_rl.sim2sim.contract import Contract

RAY_HEIGHT = 1.0e4  # m above the map centre
TERRAIN_GROUPS = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # geom group 0 only


class RayCaster:
    def __init__(self, contract: Contract, model: mujoco.MjModel):
        self.model, self.grid = model, contract.grid
        self.centre = 0.5 * (contract.grid.min(axis=0) + contract.grid.max(axis=0))
        p = len(self.grid)
        self._dist, self._geom = np.zeros(p), np.zeros(p, np.int32)

    def points_world(self, base_xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """[K, P, 2] world xy of the yaw-aligned grid (roll and pitch ignored)."""
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        gx, gy = self.grid[:, 0], self.grid[:, 1]
        return np.stack([base_xy[:, :1] + c * gx - s * gy, base_xy[:, 1:2] + s * gx + c * gy], axis=-1)

    def ground(self, data: mujoco.MjData, points: np.ndarray) -> np.ndarray:
        """points [K, P, 2] -> ground z [K, P] (top surface straight below; -inf where no terrain)."""
        out = np.empty(points.shape[:2])
        for k, pts in enumerate(points):
            origin = np.array([*pts.mean(axis=0), RAY_HEIGHT])
            vec = np.concatenate([pts - origin[:2], np.full((len(pts), 1), -RAY_HEIGHT)], axis=1)
            vec /= np.linalg.norm(vec, axis=1, keepdims=True)
            mujoco.mj_multiRay(self.model, data, origin, vec.ravel(), TERRAIN_GROUPS, 1, -1, self._geom, self._dist,
                               None, len(pts), 4.0 * RAY_HEIGHT)
            out[k] = np.where(self._dist >= 0, RAY_HEIGHT + self._dist * vec[:, 2], -np.inf)
        return out


class HeightMapSensor:
    """value = clip(base_z - ground_z - nominal_height, +-clip) x scale; with noise (paper Table 4, controller.json
    'heightmap.noise') each refresh perturbs base z and the ground before the clip and, with 'hold', the map is
    refreshed every update_period_s and held in between (random phase per robot with 'stagger')."""

    def __init__(self, contract: Contract, rays: RayCaster, count: int, rng: np.random.Generator, noise: bool):
        self.c, self.rays, self.rng, self.noise = contract, rays, rng, noise
        self.period = max(1, int(round(contract.map_period_s / contract.policy_dt)))
        self.hold = noise and contract.noise["hold"]
        self.last = np.zeros((count, len(contract.grid)), np.float32)
        self.countdown = np.zeros(count, np.int64)  # <= 0: refresh at the next update
        self.reset(np.ones(count, bool))

    def reset(self, mask: np.ndarray) -> None:
        lag = (self.rng.integers(0, self.period, len(mask)) if self.hold and self.c.noise["stagger"]
               else np.zeros(len(mask), np.int64))
        self.countdown = np.where(mask, -lag, self.countdown)

    def compute(self, data: mujoco.MjData, base_pos: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """A fresh map [K, P] (one noise draw when noisy)."""
        ground = self.rays.ground(data, self.rays.points_world(base_pos[:, :2], yaw))
        base_z = base_pos[:, 2].copy()
        if self.noise:
            n, r = self.c.noise, self.rng
            base_z += r.uniform(*n["base_z_range"], len(base_z))
            ground = ground + np.clip(r.normal(0.0, n["gaussian_std"], ground.shape), -n["gaussian_clip"],
                                      n["gaussian_clip"])
            hit = r.random(ground.shape) < n["spike_fraction"]
            sign = np.where(r.random(ground.shape) < 0.5, -1.0, 1.0)
            ground = ground + np.where(hit, sign * r.uniform(*n["spike_magnitude"], ground.shape), 0.0)
        value = np.clip(base_z[:, None] - ground - self.c.nominal_height, -self.c.map_clip, self.c.map_clip)
        return (value * self.c.map_scale).astype(np.float32)

    def update(self, data: mujoco.MjData, base_pos: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """This policy step's reading [K, P]; rays are cast only for the robots whose refresh is due."""
        if not self.hold:
            self.last = self.compute(data, base_pos, yaw)
            return self.last
        due = self.countdown <= 0
        if due.any():
            self.last[due] = self.compute(data, base_pos[due], yaw[due])
        self.countdown = np.where(due, self.countdown + self.period, self.countdown) - 1
        return self.last
