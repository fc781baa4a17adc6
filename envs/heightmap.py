"""Height map: exact terrain sampling (torch), the robot-centred sensor, its noise and the
perception-failure switch. Everything runs batched on the env's device; no loops over envs.

Pipeline each policy step (see docs/DESIGN.md, "Terrain and height map"):
    maps = sensor.update(base_pos, base_yaw)         # noisy, refreshed at 10 Hz, held in between
    maps = failure.apply(maps, episode_time_s)       # exactly zero where perception is off
and at resets: sensor.reset(env_ids); failure.reset(env_ids).
"""

from __future__ import annotations

import math

import torch

from configs.terrain import HeightMapCfg, HeightNoiseCfg, PerceptionFailureCfg


class TerrainHeightSampler:
    """Ground height of MuJoCo's triangulated heightfield at world points.

    MuJoCo cuts each hfield cell along the diagonal from sample (i, j) to (i + 1, j + 1) (x index i,
    y index j; checked against mj_ray and mujoco_warp.rays in tests/test_heightmap.py). Points off
    the grid read the nearest edge sample, i.e. the flat border's height.
    """

    def __init__(self, terrain, device: str | torch.device):
        self.device = torch.device(device)
        self.is_plane = terrain.is_plane
        self.horizontal_scale = float(terrain.horizontal_scale)
        self.origin_xy = torch.as_tensor(terrain.origin_xy, dtype=torch.float32, device=self.device)
        self.shape = tuple(terrain.heights.shape)
        # a plane needs no grid; keep a 2 x 2 of zeros so the code path stays the same
        grid = torch.zeros(2, 2) if self.is_plane else torch.from_numpy(terrain.heights)
        self.grid = grid.to(self.device, torch.float32)
        self._flat = self.grid.reshape(-1)

    def heights(self, xy: torch.Tensor) -> torch.Tensor:
        """xy [..., 2] world metres -> ground height [...]."""
        if self.is_plane:
            return torch.zeros(xy.shape[:-1], dtype=xy.dtype, device=xy.device)
        nx, ny = self.grid.shape
        uv = (xy - self.origin_xy) / self.horizontal_scale
        u = uv[..., 0].clamp(0, nx - 1)
        v = uv[..., 1].clamp(0, ny - 1)
        i = u.floor().clamp(max=nx - 2)
        j = v.floor().clamp(max=ny - 2)
        fu, fv = u - i, v - j
        idx = i.long() * ny + j.long()
        g = self._flat
        h00, h10, h01, h11 = g[idx], g[idx + ny], g[idx + 1], g[idx + ny + 1]
        lower = h00 + fu * (h10 - h00) + fv * (h11 - h10)  # triangle (i,j) (i+1,j) (i+1,j+1): fu >= fv
        upper = h00 + fv * (h01 - h00) + fu * (h11 - h01)  # triangle (i,j) (i,j+1) (i+1,j+1)
        return torch.where(fu >= fv, lower, upper)


def ground_along_x(heights, xy: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """[..., S] ground under each point xy [..., 2] shifted by offsets [..., S] m along +x (heights: a sampler's)."""
    xs = xy[..., 0:1] + offsets
    return heights(torch.stack([xs, xy[..., 1:2].expand_as(xs)], dim=-1))


def rise_ahead(heights, xy: torch.Tensor, rise: float, look: float, step: float) -> torch.Tensor:
    """[...] distance (m) along +x from each point xy [..., 2] to the first ground at least `rise` m above the ground
    under it, searched every `step` m up to `look` m (NaN: none): how far a foot is from the next step's face."""
    ds = torch.arange(0.0, look + step / 2, step, device=xy.device)
    raised = ground_along_x(heights, xy, ds.expand(*xy.shape[:-1], -1)) - heights(xy)[..., None] >= rise
    first = ds[raised.float().argmax(dim=-1)]
    return torch.where(raised.any(dim=-1), first, torch.full_like(first, float("nan")))


def cross_offsets(radius: float, device: str | torch.device = "cpu") -> torch.Tensor:
    """[4, 2] `radius` m along +-x and +-y (drop_beside's probes; made once, not per step)."""
    return radius * torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], device=device)


def drop_beside(heights, xy: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """[...] how far (m) the ground falls beside each point xy [..., 2]: the ground under it minus the lowest ground
    at xy + each of `offsets` [K, 2] (0 on flat ground; a gap's depth at its edge)."""
    return heights(xy) - heights(xy[..., None, :] + offsets).amin(dim=-1)


def _ids_to_mask(env_ids: torch.Tensor, num_envs: int, device: torch.device) -> torch.Tensor:
    mask = torch.zeros(num_envs, dtype=torch.bool, device=device)
    mask[env_ids] = True
    return mask


def _uniform(lo: float, hi: float, shape, device, generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(shape, device=device, generator=generator)


class HeightNoise:
    """One draw of the table "Heightmap Domain Randomizations": base-z offset, clipped Gaussian, spikes."""

    def __init__(self, cfg: HeightNoiseCfg, device: str | torch.device, generator: torch.Generator | None = None):
        self.cfg, self.device, self.generator = cfg, torch.device(device), generator

    def perturb(self, base_z: torch.Tensor, ground_z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """base_z [N], ground_z [N, P] -> noisy copies: base z per env, ground per point."""
        c, g, dev = self.cfg, self.generator, self.device
        if not c.enabled:
            return base_z, ground_z
        if c.base_z:
            base_z = base_z + _uniform(*c.base_z_range, base_z.shape, dev, g)
        if c.gaussian:
            ground_z = ground_z + (torch.randn(ground_z.shape, device=dev, generator=g) * c.gaussian_std).clamp(
                -c.gaussian_clip, c.gaussian_clip)
        if c.spikes:
            hit = torch.rand(ground_z.shape, device=dev, generator=g) < c.spike_fraction
            sign = torch.where(torch.rand(ground_z.shape, device=dev, generator=g) < 0.5, -1.0, 1.0)
            ground_z = ground_z + torch.where(hit, sign * _uniform(*c.spike_magnitude, ground_z.shape, dev, g), 0.0)
        return base_z, ground_z


class HeightMapSensor:
    """Robot-centred, yaw-aligned grid of ground heights, row-major with x (forward) the slow axis.

    value = clip(base_z - ground_z - nominal_height, -clip, clip) * scale.
    `compute` gives a fresh map; `update` gives the sensor reading: noisy (noise enters before the
    clip) and, with `noise.hold`, refreshed every `update_period_s` and held in between.
    """

    def __init__(self, cfg: HeightMapCfg, sampler: TerrainHeightSampler, num_envs: int, device: str | torch.device,
                 noise: HeightNoiseCfg | None = None, dt: float = 0.02, generator: torch.Generator | None = None):
        self.cfg, self.sampler, self.num_envs = cfg, sampler, num_envs
        self.device, self.generator = torch.device(device), generator
        self.noise_cfg = noise if noise is not None else HeightNoiseCfg(enabled=False)
        self.noise = HeightNoise(self.noise_cfg, self.device, generator)
        xs, ys = self._axis(cfg.x_range), self._axis(cfg.y_range)
        self.nx, self.ny = len(xs), len(ys)
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")
        self.points_local = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)  # [P, 2]
        self.num_points = self.points_local.shape[0]
        self.last_map = torch.zeros(num_envs, self.num_points, device=self.device)
        # refresh period in policy steps of dt; integer countdowns cannot drift
        self.period_steps = max(1, int(round(self.noise_cfg.update_period_s / dt)))
        self._countdown = torch.zeros(num_envs, dtype=torch.long, device=self.device)  # <= 0: refresh now
        self.reset(torch.arange(num_envs, device=self.device))

    def _axis(self, rng: tuple[float, float]) -> torch.Tensor:
        n = int(round((rng[1] - rng[0]) / self.cfg.spacing)) + 1
        return rng[0] + self.cfg.spacing * torch.arange(n, device=self.device, dtype=torch.float32)

    def points_world(self, base_pos: torch.Tensor, base_yaw: torch.Tensor) -> torch.Tensor:
        """World xy [N, P, 2] of the grid points for bases at base_pos [N, >=2] with yaw [N]."""
        c, s = torch.cos(base_yaw)[:, None], torch.sin(base_yaw)[:, None]
        px, py = self.points_local[:, 0], self.points_local[:, 1]
        return torch.stack([base_pos[:, 0:1] + c * px - s * py, base_pos[:, 1:2] + s * px + c * py], dim=-1)

    def compute(self, base_pos: torch.Tensor, base_yaw: torch.Tensor, noisy: bool = False) -> torch.Tensor:
        """A fresh map [N, P] for bases at base_pos [N, 3] with yaw [N] (one noise draw when noisy)."""
        ground = self.sampler.heights(self.points_world(base_pos, base_yaw))
        base_z = base_pos[:, 2]
        if noisy:
            base_z, ground = self.noise.perturb(base_z, ground)
        c = self.cfg
        return (base_z[:, None] - ground - c.nominal_height).clamp(-c.clip, c.clip) * c.scale

    def reset(self, env_ids: torch.Tensor) -> None:
        """Reset envs refresh at their next update; with stagger the one after comes 1..period_steps later."""
        self.reset_masked(_ids_to_mask(env_ids, self.num_envs, self.device))

    def reset_masked(self, mask: torch.Tensor) -> None:
        """As `reset`, for a boolean mask [N]: no host read of which envs reset."""
        if self.noise_cfg.stagger:
            lag = torch.randint(0, self.period_steps, (self.num_envs,), device=self.device, generator=self.generator)
        else:
            lag = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self._countdown = torch.where(mask, -lag, self._countdown)

    def update(self, base_pos: torch.Tensor, base_yaw: torch.Tensor) -> torch.Tensor:
        """The sensor reading [N, P] for this policy step (call once per step)."""
        fresh = self.compute(base_pos, base_yaw, noisy=self.noise_cfg.enabled)
        if not (self.noise_cfg.enabled and self.noise_cfg.hold):
            self.last_map = fresh
            return fresh
        due = self._countdown <= 0
        self.last_map = torch.where(due[:, None], fresh, self.last_map)
        # a due countdown lies in (-period_steps, 0]: adding a whole period keeps each env's phase
        self._countdown = torch.where(due, self._countdown + self.period_steps, self._countdown) - 1
        return self.last_map


class PerceptionFailure:
    """Perception on/off per env: a manual switch and a schedule; off means the map is exactly zero."""

    def __init__(self, cfg: PerceptionFailureCfg, num_envs: int, device: str | torch.device,
                 generator: torch.Generator | None = None):
        if cfg.mode not in ("none", "from_time", "random"):
            raise ValueError(f"perception failure mode must be 'none', 'from_time' or 'random', got {cfg.mode!r}")
        self.cfg, self.num_envs, self.device, self.generator = cfg, num_envs, torch.device(device), generator
        self.switch = torch.ones(num_envs, dtype=torch.bool, device=self.device)  # set_available's mask
        self.off_start = torch.full((num_envs,), math.inf, device=self.device)  # scheduled window, episode seconds
        self.off_end = torch.full((num_envs,), math.inf, device=self.device)
        self.reset(torch.arange(num_envs, device=self.device))
        self.available = self.switch.clone()

    def set_available(self, mask: torch.Tensor, env_ids: torch.Tensor | None = None) -> None:
        """Manual switch: False -> zero maps until set back to True (all envs, or env_ids)."""
        mask = torch.as_tensor(mask, dtype=torch.bool, device=self.device)
        if env_ids is None:
            self.switch[:] = mask
        else:
            self.switch[env_ids] = mask

    def reset(self, env_ids: torch.Tensor, episode_length_s: float | None = None) -> None:
        """New episodes: draw each env's failure window ("random", its start capped by the episode length)
        or set the common one ("from_time")."""
        self.reset_masked(_ids_to_mask(env_ids, self.num_envs, self.device), episode_length_s)

    def reset_masked(self, mask: torch.Tensor, episode_length_s: float | None = None) -> None:
        """As `reset`, for a boolean mask [N]: no host read of which envs reset."""
        n = self.num_envs
        start = torch.full((n,), math.inf, device=self.device)
        end = torch.full((n,), math.inf, device=self.device)
        if self.cfg.mode == "from_time":
            start[:] = self.cfg.off_time_s
        elif self.cfg.mode == "random":
            fails = torch.rand(n, device=self.device, generator=self.generator) < self.cfg.fraction
            lo, hi = self.cfg.start_range_s
            hi = hi if episode_length_s is None else min(hi, episode_length_s)
            t0 = _uniform(lo, hi, (n,), self.device, self.generator)
            start = torch.where(fails, t0, start)
            end = torch.where(fails, t0 + self.cfg.duration_s, end)
        self.off_start = torch.where(mask, start, self.off_start)
        self.off_end = torch.where(mask, end, self.off_end)

    def is_available(self, episode_time_s: torch.Tensor) -> torch.Tensor:
        scheduled_off = (episode_time_s >= self.off_start) & (episode_time_s < self.off_end)
        return self.switch & ~scheduled_off

    def apply(self, maps: torch.Tensor, episode_time_s: torch.Tensor) -> torch.Tensor:
        """maps [N, P] with the rows of envs without perception set to exactly zero; also sets `available`."""
        self.available = self.is_available(episode_time_s)
        return torch.where(self.available[:, None], maps, torch.zeros((), dtype=maps.dtype, device=maps.device))
