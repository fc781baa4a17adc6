"""Domain randomization (table "Robot Domain Randomizations"): sampled per env at every reset,
written straight into the simulator's per-world model fields and PD buffers, and reported as
the environment parameters e_t of the `privileged` observation group."""

from __future__ import annotations

import torch

from configs.env import ControlCfg, RandomizationCfg
from envs.sim import Simulator

# Layout of e_t (docs/DESIGN.md): mass 1, CoM 3, friction 1, motor strength 12, Kp 1, Kd 1, delay 1.
NUM_ENV_PARAMS = 20


class DomainRandomizer:
    def __init__(self, cfg: RandomizationCfg, control: ControlCfg, sim: Simulator, base_body: int,
                 terrain_geoms: list[int], generator: torch.Generator):
        self.cfg = cfg
        self.control = control
        self.sim = sim
        self.base_body = base_body
        self.rng = generator
        n, dev = sim.num_envs, sim.torch_device
        # every ground geom (hfield blocks and boxes) gets the env's friction; a device index, not a list per write
        self.terrain_geoms = torch.as_tensor(terrain_geoms, dtype=torch.long, device=dev)
        self.added_mass = torch.zeros(n, device=dev)
        self.com_offset = torch.zeros(n, 3, device=dev)
        self.friction = torch.full((n,), float(sim.default_geom_friction[terrain_geoms[0], 0]), device=dev)
        self.motor_strength = torch.ones(n, sim.num_joints, device=dev)
        self.kp_factor = torch.ones(n, device=dev)
        self.kd_factor = torch.ones(n, device=dev)
        self.delay_steps = torch.zeros(n, dtype=torch.int32, device=dev)
        self.max_delay_steps = int(round(cfg.max_delay_s / sim.cfg.dt))

    def _uniform(self, lo_hi: tuple[float, float], *shape: int) -> torch.Tensor:
        lo, hi = lo_hi
        return lo + (hi - lo) * torch.rand(*shape, device=self.sim.torch_device, generator=self.rng)

    def sample(self, mask: torch.Tensor) -> None:
        """Draw new parameters where `mask` [N] is set and write every env's into the simulator (no host read)."""
        if not self.cfg.enabled:
            return
        n, c, sim, m = self.sim.num_envs, self.cfg, self.sim, mask
        pick = lambda new, old: torch.where(m.view(-1, *[1] * (old.dim() - 1)), new, old)  # noqa: E731
        self.added_mass = pick(self._uniform(c.added_mass, n), self.added_mass)
        self.com_offset = pick(self._uniform(c.com_offset, n, 3) * c.com_offset_scale, self.com_offset)
        self.friction = pick(self._uniform(c.friction, n), self.friction)
        self.motor_strength = pick(self._uniform(c.motor_strength, n, sim.num_joints), self.motor_strength)
        self.kp_factor = pick(self._uniform(c.kp_factor, n), self.kp_factor)
        self.kd_factor = pick(self._uniform(c.kd_factor, n), self.kd_factor)
        delay = torch.randint(0, self.max_delay_steps + 1, (n,), device=sim.torch_device, generator=self.rng,
                              dtype=torch.int32)
        self.delay_steps = pick(delay, self.delay_steps)
        self.apply()

    def apply(self) -> None:
        """Write the current parameters of every env into the per-world model and PD buffers."""
        sim, b = self.sim, self.base_body
        sim.body_mass[:, b] = sim.default_body_mass[b] + self.added_mass
        sim.body_ipos[:, b] = sim.default_body_ipos[b] + self.com_offset
        sim.geom_friction[:, self.terrain_geoms, 0] = self.friction[:, None]
        sim.motor_strength.copy_(self.motor_strength)
        sim.kp.copy_(self.control.kp * self.kp_factor[:, None].expand_as(sim.kp))
        sim.kd.copy_(self.control.kd * self.kd_factor[:, None].expand_as(sim.kd))
        sim.delay_steps.copy_(self.delay_steps)

    def env_params(self) -> torch.Tensor:
        """e_t [N, 20]: the sampled parameters, scaled to order one."""
        delay = self.delay_steps.float() / max(self.max_delay_steps, 1)
        return torch.cat([
            self.added_mass[:, None],
            self.com_offset * 10.0,
            self.friction[:, None],
            self.motor_strength,
            self.kp_factor[:, None],
            self.kd_factor[:, None],
            delay[:, None],
        ], dim=1)

    def push_velocity(self, num: int) -> torch.Tensor:
        """Random xy velocity kicks of magnitude in [0, push_vel_xy] and random direction."""
        speed = self._uniform((0.0, self.cfg.push_vel_xy), num)
        angle = self._uniform((-torch.pi, torch.pi), num)
        return torch.stack([speed * torch.cos(angle), speed * torch.sin(angle)], dim=1)
