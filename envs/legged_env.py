"""The batched Go2 environment on MuJoCo-Warp: an rsl-rl `VecEnv` with the observation groups
`proprio`, `proprio_history`, `privileged` and `heightmap` (docs/DESIGN.md).

One `step()` is: actions -> PD targets -> `decimation` captured physics sub-steps -> robot state
-> commands, pushes -> terminations -> rewards -> resets -> observations. Everything is a torch
tensor on `device`, no Python loop runs over envs, and nothing is read back to the host except
the periodic overflow check (`cfg.sim.fault_check_interval`).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from configs.env import JOINT_NAMES, LeggedEnvCfg, TerminationCfg
from envs.heightmap import HeightMapSensor, PerceptionFailure, TerrainHeightSampler, cross_offsets, drop_beside
from envs.randomization import DomainRandomizer
from envs.rewards import RewardManager, RewardState
from envs.rotations import quat_rotate_inverse, roll_pitch_yaw, wrap_to_pi, yaw_quat
from envs.sim import Simulator
from envs.terrain import Terrain, TerrainCurriculum
from mbc_rl.obs_layout import PRIV_ENV, PRIV_LIN_VEL, PROPRIO_DIM  # the contract, one home: read, not repeated

FEET = ("FL", "FR", "RL", "RR")


class LeggedEnv(VecEnv):
    def __init__(self, cfg: LeggedEnvCfg, num_envs: int, device: str = "cpu"):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if cfg.rewards.tracking_frame == "heading" and not cfg.commands.heading_command:
            raise ValueError("rewards.tracking_frame='heading' tracks the command in the heading target's frame, which "
                             "needs commands.heading_command=True (fix: turn it on, or use tracking_frame='base')")
        wp.init()
        self.cfg = cfg
        self.num_envs = num_envs
        self.num_actions = len(JOINT_NAMES)
        self.device = torch.device(device)
        self.rng = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.dt = cfg.sim.dt * cfg.sim.decimation
        self.max_episode_length = int(math.ceil(cfg.termination.episode_length_s / self.dt))

        self.terrain = Terrain(cfg.terrain)
        spec = mujoco.MjSpec.from_file(cfg.sim.xml)
        self.terrain_geom_names = self.terrain.add_to_spec(spec)
        self.mj_model = spec.compile()
        self.sim = Simulator(self.mj_model, num_envs, device, cfg.sim, cfg.control)
        self._init_model_indices()
        self.randomizer = DomainRandomizer(cfg.randomization, cfg.control, self.sim, self.base_body,
                                           self.terrain_geoms, self.rng)
        self.curriculum = TerrainCurriculum(self.terrain, num_envs, self.device, generator=self.rng)
        sampler = TerrainHeightSampler(self.terrain, self.device)
        self.heightmap_sensor = HeightMapSensor(cfg.heightmap, sampler, num_envs, self.device,
                                                noise=cfg.heightmap_noise, dt=self.dt, generator=self.rng)
        self.heightmap_grid = (self.heightmap_sensor.nx, self.heightmap_sensor.ny)  # the maps' layout (edge test)
        self.perception = PerceptionFailure(cfg.perception_failure, num_envs, self.device, generator=self.rng)
        self.rewards = RewardManager(cfg.rewards, self.dt, num_envs, self.device)
        self._init_buffers()
        self.reset()
        self._init_spaces()

    # --- set-up -------------------------------------------------------------------------------
    def _init_model_indices(self) -> None:
        m = self.mj_model
        names = [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)]
        if names != JOINT_NAMES:
            raise ValueError(f"actuator order {names} differs from the expected {JOINT_NAMES}")
        self.base_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
        self.terrain_geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in self.terrain_geom_names]
        if not self.terrain_geoms or min(self.terrain_geoms) < 0:
            raise ValueError("the terrain must add its ground geoms and return their names (envs/terrain.py)")
        self.foot_geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{f}_foot") for f in FEET]
        self.foot_radius = torch.tensor(m.geom_size[self.foot_geoms, 0], dtype=torch.float32, device=self.device)
        self._foot_geom_ids = torch.tensor(self.foot_geoms, dtype=torch.long, device=self.device)  # no per-step copy
        adr = {m.sensor(i).name: int(m.sensor_adr[i]) for i in range(m.nsensor)}
        self.foot_force_adr = [adr[f"{f}_foot_force"] for f in FEET]
        self.base_force_adr, self.head_force_adr = adr["base_force"], adr["head_force"]
        ranges = torch.tensor(m.jnt_range[1:1 + self.num_actions], dtype=torch.float32, device=self.device)
        mid, half = ranges.mean(dim=1), 0.5 * (ranges[:, 1] - ranges[:, 0])
        k = self.cfg.rewards.soft_dof_pos_limit
        self.soft_joint_limits = torch.stack([mid - k * half, mid + k * half], dim=1)

    def _init_buffers(self) -> None:
        n, a, dev = self.num_envs, self.num_actions, self.device
        f32 = dict(device=dev, dtype=torch.float32)
        self.default_joint_pos = torch.tensor(self.cfg.control.default_joint_pos, **f32)
        self.actions = torch.zeros(n, a, **f32)
        self.last_actions = torch.zeros(n, a, **f32)
        self.last_joint_vel = torch.zeros(n, a, **f32)
        self.last_torques = torch.zeros(n, a, **f32)
        self.commands = torch.zeros(n, 3, **f32)
        self.heading_target = torch.zeros(n, **f32)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        self.reset_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self.time_out_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self.terminated = torch.zeros(n, dtype=torch.bool, device=dev)
        self.origins = torch.zeros(n, 3, **f32)
        self.history = torch.zeros(n, self.cfg.obs.history_length, PROPRIO_DIM, **f32)
        self.nan_resets = torch.zeros((), dtype=torch.long, device=dev)
        self.unstable_resets = torch.zeros((), dtype=torch.long, device=dev)
        self.gravity_world = torch.tensor([[0.0, 0.0, -1.0]], **f32).expand(n, 3)
        sc = self.cfg.obs.scales
        self._command_scale = torch.tensor([sc.command_lin, sc.command_lin, sc.command_yaw], **f32)
        self._step_count = 0
        self._resample_every = max(1, int(round(self.cfg.commands.resampling_time / self.dt)))
        self._push_every = max(1, int(round(self.cfg.randomization.push_interval_s / self.dt)))
        self.extras: dict = {}
        # swing timers, kept only when feet_air_time is weighted (a few ops per step otherwise spent for nothing)
        self._track_air_time = "feet_air_time" in self.rewards.scales
        self.feet_air_time = torch.zeros(n, 4, **f32)
        self.last_contacts = torch.zeros(n, 4, dtype=torch.bool, device=dev)
        self.in_contact = torch.zeros(n, 4, dtype=torch.bool, device=dev)  # this step or the last
        self.touchdown = torch.zeros(n, 4, dtype=torch.bool, device=dev)
        # swing height, kept only when feet_clearance is weighted: the feet's xy at the last step's reward
        self._track_clearance = "feet_clearance" in self.rewards.scales
        steps = int(round(self.cfg.rewards.swing_lookahead / 0.05))
        self._lookahead_offsets = torch.arange(steps + 1, device=self.device, dtype=torch.float32) * 0.05
        self.last_foot_xy = torch.zeros(n, 4, 2, **f32)
        self.foot_speed_xy = torch.zeros(n, 4, **f32)
        # feet on drop rims, read only when feet_edge is weighted
        self._track_edges = "feet_edge" in self.rewards.scales
        self._edge_offsets = cross_offsets(self.cfg.rewards.edge_radius, self.device)

    def _init_spaces(self) -> None:
        groups = {k: v.shape[1:] for k, v in self.obs.items()}
        box = lambda shape: gym.spaces.Box(-np.inf, np.inf, shape=tuple(shape), dtype=np.float32)  # noqa: E731
        self.single_observation_space = gym.spaces.Dict({k: box(s) for k, s in groups.items()})
        clip = self.cfg.control.clip_actions
        self.single_action_space = gym.spaces.Box(-clip, clip, shape=(self.num_actions,), dtype=np.float32)

    # --- robot state views ------------------------------------------------------------------
    def _refresh_state(self) -> None:
        qpos, qvel = self.sim.qpos, self.sim.qvel
        self.base_pos = qpos[:, 0:3]
        self.base_quat = qpos[:, 3:7]
        self.joint_pos = qpos[:, 7:7 + self.num_actions]
        self.joint_vel = qvel[:, 6:6 + self.num_actions]
        self.base_lin_vel = quat_rotate_inverse(self.base_quat, qvel[:, 0:3])  # free joint: world linear vel
        self.base_ang_vel = qvel[:, 3:6]  # free joint: angular velocity already in the body frame
        self.projected_gravity = quat_rotate_inverse(self.base_quat, self.gravity_world)
        self.roll, self.pitch, self.yaw = roll_pitch_yaw(self.base_quat)
        sd = self.sim.sensordata
        self.foot_forces = torch.stack([sd[:, i:i + 3] for i in self.foot_force_adr], dim=1)
        self.base_force = sd[:, self.base_force_adr:self.base_force_adr + 3]
        self.head_force = sd[:, self.head_force_adr:self.head_force_adr + 3]

    # --- VecEnv API ---------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self.obs

    def reset(self) -> TensorDict:
        self._reset_masked(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self.sim.forward()
        self._refresh_state()
        self.obs = self._compute_observations()
        return self.obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be [{self.num_envs}, {self.num_actions}], got {list(actions.shape)}")
        clip = self.cfg.control.clip_actions
        self.actions = torch.clamp(actions.to(self.device, torch.float32), -clip, clip)
        self.sim.target_prev.copy_(self.sim.target_new)
        self.sim.target_new.copy_(self.default_joint_pos + self.cfg.control.action_scale * self.actions)
        self.sim.step()
        self._step_count += 1
        self.episode_length_buf += 1
        self.non_finite = self._sanitize_faults()
        self._refresh_state()

        self._update_commands()
        self._push_robots()
        self._check_termination()
        if self._track_air_time:
            self._update_air_time()
        if self._track_clearance:
            self._update_foot_speed()
        rewards = self.rewards.compute(self._reward_state())
        if self._track_air_time:
            self.feet_air_time.masked_fill_(self.in_contact, 0.0)  # after the reward read the landing swing's time

        self.extras = {"time_outs": self.time_out_buf.clone(), "log": {}}
        self.rewards.finish_episodes(self.reset_buf)
        self._reset_masked(self.reset_buf)
        self._refresh_state()
        if self._step_count % self.cfg.episode_log_interval == 0:
            self.extras["log"].update(self.rewards.episode_log(self.cfg.termination.episode_length_s))
            self.extras["log"].update({f"/Curriculum/{k}": v for k, v in self.curriculum.take_move_shares().items()})
            self.extras["log"].update({f"/Curriculum/level_{k}": v for k, v in self.curriculum.mean_level_by_type().items()})
        self.extras["log"]["/Curriculum/terrain_level"] = self.curriculum.mean_level()
        self.extras["log"]["/Faults/nan_resets"] = self.nan_resets.float()
        self.extras["log"]["/Faults/unstable_resets"] = self.unstable_resets.float()
        self._check_overflow()

        self.last_actions.copy_(self.actions)
        self.last_joint_vel.copy_(self.joint_vel)
        self.last_torques.copy_(self.sim.torques)
        self.obs = self._compute_observations()
        return self.obs, rewards, self.reset_buf.clone(), self.extras

    # --- per-step logic -----------------------------------------------------------------------
    def _update_commands(self) -> None:
        self._resample_commands((self.episode_length_buf % self._resample_every) == 0)
        self._heading_yaw_command(self.yaw)

    def _heading_yaw_command(self, yaw: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """The yaw-rate command from the heading error (legged_gym's heading controller), where `mask` is set."""
        if self.cfg.commands.heading_command:
            err = wrap_to_pi(self.heading_target - yaw)
            rate = torch.clamp(self.cfg.commands.heading_stiffness * err, -1.0, 1.0)
            self.commands[:, 2] = rate if mask is None else torch.where(mask, rate, self.commands[:, 2])

    def _resample_commands(self, mask: torch.Tensor) -> None:
        """New commands where `mask` [N] is set (drawn for all envs, kept where due: no host read)."""
        c, n = self.cfg.commands, self.num_envs
        u = lambda lo_hi: lo_hi[0] + (lo_hi[1] - lo_hi[0]) * torch.rand(n, device=self.device, generator=self.rng)  # noqa: E731
        new = torch.stack([u(c.lin_vel_x), u(c.lin_vel_y), u(c.ang_vel_yaw)], dim=1)
        small = torch.norm(new[:, :2], dim=1, keepdim=True) < c.small_command_threshold
        new[:, :2] *= (~small).float()
        self.commands = torch.where(mask[:, None], new, self.commands)
        self.heading_target = torch.where(mask, u(c.heading), self.heading_target)

    def _update_air_time(self) -> None:
        """legged_gym's swing timers: a contact counts if seen this step or the last (contact sensors flicker on
        uneven ground); a foot lands when it was in the air and is in contact now."""
        contact = self.foot_contact()
        self.in_contact = contact | self.last_contacts
        self.last_contacts = contact
        self.touchdown = (self.feet_air_time > 0.0) & self.in_contact
        self.feet_air_time += self.dt

    def _update_foot_speed(self) -> None:
        """Each foot's horizontal speed over the last policy step, from the xy this read kept at the last step; 0 on
        an episode's first step, whose kept xy is the previous episode's, and in a world the fault check just put
        back to the model defaults (its feet jumped there: a bogus speed of ~1000 m/s)."""
        xy = self.foot_positions()[..., :2]
        moved = torch.norm(xy - self.last_foot_xy, dim=2) / self.dt
        fresh = (self.episode_length_buf > 1) & ~self.non_finite
        self.foot_speed_xy = moved * fresh.float().unsqueeze(1)
        self.last_foot_xy.copy_(xy)

    def _push_robots(self) -> None:
        if not self.cfg.randomization.enabled or self.cfg.randomization.push_vel_xy <= 0.0:
            return
        due = (self.episode_length_buf % self._push_every) == 0
        kick = self.randomizer.push_velocity(self.num_envs) * due.float().unsqueeze(1)
        self.sim.qvel[:, 0:2] += kick  # a velocity impulse on the base, legged_gym style

    def fell(self, rule: TerminationCfg | None = None) -> torch.Tensor:
        """[N] bool: the failure rule (the env's own, or another, e.g. training's inside the play env) holds now."""
        t = rule or self.cfg.termination
        fell = (torch.abs(self.roll) > t.max_roll) | (torch.abs(self.pitch) > t.max_pitch)
        if t.base_contact:
            fell |= torch.norm(self.base_force, dim=1) > t.base_contact_force
        return fell

    def _check_termination(self) -> None:
        fell = self.fell()
        # a world reset for a simulator fault ends its episode without a failure penalty
        self.time_out_buf = (self.episode_length_buf >= self.max_episode_length) | self.non_finite
        self.terminated = fell & ~self.time_out_buf
        self.reset_buf = fell | self.time_out_buf

    def _reward_state(self) -> RewardState:
        clearance = self.foot_clearance(lookahead=True) if self._track_clearance else None
        heading_vel = self.lin_vel_in_heading_frame() if self.cfg.rewards.tracking_frame == "heading" else None
        return RewardState(
            base_lin_vel=self.base_lin_vel, base_ang_vel=self.base_ang_vel,
            projected_gravity=self.projected_gravity, commands=self.commands,
            joint_pos=self.joint_pos, joint_vel=self.joint_vel, last_joint_vel=self.last_joint_vel,
            default_joint_pos=self.default_joint_pos, soft_joint_limits=self.soft_joint_limits,
            actions=self.actions, last_actions=self.last_actions, torques=self.sim.torques,
            last_torques=self.last_torques, foot_forces=self.foot_forces, base_force=self.base_force,
            head_force=self.head_force, terminated=self.terminated, dt=self.dt,
            touchdown=self.touchdown, air_time=self.feet_air_time, foot_clearance=clearance,
            foot_speed_xy=self.foot_speed_xy, lin_vel_heading_xy=heading_vel,
            feet_at_edge=self.feet_at_edge() if self._track_edges else None,
        )

    def _sanitize_faults(self) -> torch.Tensor:
        """Worlds whose state went NaN/inf or blew up (a velocity no Go2 can reach) are put back to the model
        defaults at once (no host read), counted, and reset properly with the other done envs at the end of the step."""
        qvel, limit = self.sim.qvel, self.cfg.sim.fault_velocity
        finite = torch.isfinite(self.sim.qpos).all(dim=1) & torch.isfinite(qvel).all(dim=1)
        bad = ~finite | (qvel.abs().amax(dim=1) > limit)
        self.sim.reset_worlds_masked(bad)
        self.sim.sensordata.nan_to_num_(0.0, 0.0, 0.0)
        self.nan_resets += (~finite).sum()
        self.unstable_resets += (finite & bad).sum()
        return bad

    def _check_overflow(self) -> None:
        """Every `fault_check_interval` steps, one host read of MuJoCo-Warp's overflow flags."""
        if self._step_count % self.cfg.sim.fault_check_interval == 0:
            report = self.sim.overflow_report()
            if report:
                warnings.warn(report, RuntimeWarning, stacklevel=3)
                self.extras["log"]["/Faults/overflow"] = torch.ones((), device=self.device)
                for name, share in self.sim.last_overflow_worlds.items():  # how often, not only whether
                    self.extras["log"][f"/Faults/overflow_{name.lower()}_share"] = torch.tensor(share, device=self.device)

    # --- resets -------------------------------------------------------------------------------
    def reset_idx(self, env_ids: torch.Tensor) -> None:
        """Reset any subset of envs inside the batch (by index): terrain level, state, randomization, buffers."""
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[env_ids] = True
        self._reset_masked(mask)

    def _reset_masked(self, mask: torch.Tensor) -> None:
        """Reset the envs where `mask` [N] is set. Everything is drawn for all envs and kept where the mask is
        set, so the step never waits for the host to learn which envs finished."""
        n, m1 = self.num_envs, mask[:, None]
        cur = self.curriculum
        if self._step_count > 0:
            walked = torch.norm(self.sim.qpos[:, :2] - self.origins[:, :2], dim=1)
            commanded = torch.norm(self.commands[:, :2], dim=1) * self.cfg.termination.episode_length_s
            origins = cur.update_masked(mask, walked, commanded)
        else:
            origins = cur.origins(cur.levels, cur.cols)
        self.origins = torch.where(m1, origins, self.origins)
        self.sim.reset_worlds_masked(mask)
        self.randomizer.sample(mask)

        rand = lambda *s: torch.rand(*s, device=self.device, generator=self.rng)  # noqa: E731
        lo, hi = self.cfg.init_state.joint_pos_range
        spread = self.cfg.init_state.spawn_xy_range
        yaw_lo, yaw_hi = self.cfg.init_state.yaw_range
        joints = self.default_joint_pos * (lo + (hi - lo) * rand(n, self.num_actions))
        joints = torch.max(torch.min(joints, self.soft_joint_limits[:, 1]), self.soft_joint_limits[:, 0])
        xy = self.origins[:, :2] + (2.0 * rand(n, 2) - 1.0) * spread
        yaw = yaw_lo + (yaw_hi - yaw_lo) * rand(n)
        spawn = torch.cat([
            xy,
            self.origins[:, 2:3] + self.cfg.init_state.base_height,
            yaw_quat(yaw),
            joints,
        ], dim=1)
        sim = self.sim
        sim.qpos.copy_(torch.where(m1, spawn, sim.qpos))
        sim.qvel.masked_fill_(m1, 0.0)
        sim.target_new.copy_(torch.where(m1, joints, sim.target_new))
        sim.target_prev.copy_(torch.where(m1, joints, sim.target_prev))
        sim.torques.masked_fill_(m1, 0.0)
        sim.sensordata.masked_fill_(m1, 0.0)
        for buf in (self.actions, self.last_actions, self.last_joint_vel, self.last_torques, self.feet_air_time):
            buf.masked_fill_(m1, 0.0)
        self.last_contacts.masked_fill_(m1, False)
        self.episode_length_buf.masked_fill_(mask, 0)  # history is refilled from the first frame
        self._resample_commands(mask)
        # the first observation (it fills all the history frames) carries the heading controller's yaw rate, as every
        # later one does, not the random draw that _resample_commands makes for the free yaw-rate mode
        self._heading_yaw_command(yaw, mask)
        self.heightmap_sensor.reset_masked(mask)
        self.perception.reset_masked(mask)

    # --- observations -------------------------------------------------------------------------
    def _noise(self, shape: tuple[int, ...], level: float) -> torch.Tensor:
        if not self.cfg.obs.noise.enabled or level == 0.0:
            return torch.zeros(shape, device=self.device)
        return (2.0 * torch.rand(shape, device=self.device, generator=self.rng) - 1.0) * level

    def _proprio(self) -> torch.Tensor:
        s, nz, n = self.cfg.obs.scales, self.cfg.obs.noise, self.num_envs
        return torch.cat([
            (self.base_ang_vel + self._noise((n, 3), nz.ang_vel)) * s.ang_vel,
            self.projected_gravity + self._noise((n, 3), nz.gravity),
            self.commands * self._command_scale,
            (self.joint_pos - self.default_joint_pos + self._noise((n, 12), nz.joint_pos)) * s.joint_pos,
            (self.joint_vel + self._noise((n, 12), nz.joint_vel)) * s.joint_vel,
            self.actions,
        ], dim=1)

    def _heightmap(self) -> torch.Tensor:
        maps = self.heightmap_sensor.update(self.base_pos, self.yaw)  # noisy, refreshed at 10 Hz
        return self.perception.apply(maps, self.episode_length_buf.float() * self.dt)

    def _compute_observations(self) -> TensorDict:
        clip = self.cfg.obs.clip
        proprio = torch.clamp(self._proprio(), -clip, clip)
        fresh = (self.episode_length_buf == 0).view(-1, 1, 1)
        self.history = torch.where(fresh, proprio.unsqueeze(1).expand_as(self.history),
                                   torch.cat([self.history[:, 1:], proprio.unsqueeze(1)], dim=1))
        privileged = torch.cat([self.base_lin_vel * self.cfg.obs.scales.lin_vel, self.randomizer.env_params()], dim=1)
        return TensorDict({
            "proprio": proprio,
            "proprio_history": self.history.flatten(1),
            "privileged": privileged,
            "heightmap": self._heightmap(),
        }, batch_size=[self.num_envs], device=self.device)

    # --- perception failure -------------------------------------------------------------------
    def set_heightmap_available(self, mask: torch.Tensor) -> None:
        """Per env: False switches the height map off (exactly zero) until switched back on."""
        self.perception.set_available(mask.to(self.device, torch.bool))

    # --- helpers for tests, play and eval -----------------------------------------------------
    def lin_vel_in_heading_frame(self) -> torch.Tensor:
        """[N, 2] world xy velocity rotated by minus the heading target: x is progress along the commanded heading."""
        v, c, s = self.sim.qvel[:, 0:2], torch.cos(self.heading_target), torch.sin(self.heading_target)
        return torch.stack([c * v[:, 0] + s * v[:, 1], c * v[:, 1] - s * v[:, 0]], dim=1)

    def foot_positions(self) -> torch.Tensor:
        """[N, 4, 3] world position of each foot sphere's centre (FL, FR, RL, RR)."""
        return self.sim.geom_xpos[:, self._foot_geom_ids]

    def foot_contact(self) -> torch.Tensor:
        """[N, 4] bool: each foot's contact force is above `rewards.foot_contact_force` this step."""
        return torch.norm(self.foot_forces, dim=2) > self.cfg.rewards.foot_contact_force

    def feet_at_edge(self) -> torch.Tensor:
        """[N, 4] bool: the foot is in contact and the ground within `rewards.edge_radius` of it falls more than
        `rewards.edge_drop` (it stands on a gap's or pit's rim; feet_edge)."""
        drop = drop_beside(self.heightmap_sensor.sampler.heights, self.foot_positions()[..., :2], self._edge_offsets)
        return self.foot_contact() & (drop > self.cfg.rewards.edge_drop)

    def foot_clearance(self, lookahead: bool = False) -> torch.Tensor:
        """[N, 4] gap (m) between each foot sphere's bottom and the ground right below it: 0 in stance, the lift in
        swing (a blind robot climbs a step only if it lifts its feet above the riser). `lookahead` (the reward's):
        the ground is the highest within `rewards.swing_lookahead` ahead of the foot, along the base heading."""
        feet = self.foot_positions()
        heights = self.heightmap_sensor.sampler.heights
        if not lookahead or self._lookahead_offsets.numel() == 1:  # the ground right below: no heading needed
            return feet[..., 2] - self.foot_radius - heights(feet[..., :2])
        heading = torch.stack([torch.cos(self.yaw), torch.sin(self.yaw)], dim=1)  # [N, 2]
        ahead = self._lookahead_offsets[None, None, :, None] * heading[:, None, None, :]  # [N, 1, K, 2], 0 first
        return feet[..., 2] - self.foot_radius - heights(feet[:, :, None, :2] + ahead).amax(dim=2)
