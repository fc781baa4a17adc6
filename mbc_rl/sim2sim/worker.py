"""One shard of robots (a few lanes, one MjModel) run for a whole rollout: the 50 Hz controller, the 200 Hz PD with
delay, the height map, and the states the metrics need. Runs in its own process (cli.py starts one per core);
imports numpy, mujoco and onnxruntime only (torch only for --format torchscript)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mbc_rl.sim2sim.contract import Contract, from_metadata
from mbc_rl.sim2sim.courses import Course
from mbc_rl.sim2sim.heightmap import HeightMapSensor, RayCaster
from mbc_rl.sim2sim.observe import History, RobotState, heading_yaw_rate, proprio
from mbc_rl.sim2sim.pd import delayed_target, pd_torque
from mbc_rl.sim2sim.policy import load_policy
from mbc_rl.sim2sim.scene import build_scene

SPAWN_HEIGHT = 0.42  # m above the platform (configs.env InitStateCfg.base_height)
SPAWN_XY = 0.5  # m, uniform offset about the lane's spawn point (InitStateCfg.spawn_xy_range)
SPAWN_JOINTS = (0.5, 1.5)  # x default pose (InitStateCfg.joint_pos_range), clipped to the soft limits
SOFT_LIMIT = 0.9  # share of the joint range (RewardCfg.soft_dof_pos_limit)
FAULT_VELOCITY = 100.0  # m/s or rad/s: a blown-up robot is put back to its spawn and counted (SimCfg)
COLLISION_FORCE = 0.1  # N on base or head: a body collision (RewardCfg.collision_force_threshold)
FOOT_CONTACT_FORCE = 1.0  # N (RewardCfg.foot_contact_force)


@dataclass
class Job:
    meta: dict  # validated controller.json
    controller_dir: str
    fmt: str
    xml: str
    course: Course
    lanes: list[int]
    steps: int
    drop_step: int | None  # first observation index with a dark map (0: dark from the start); None: always on
    heightmap_noise: bool
    delay_steps: int | None  # None: drawn per robot in controller.json's action_delay range
    command: tuple[float, float, float]  # v_x, v_y, heading
    seed: int


class Shard:
    """K robots in one scene; `observe()`, `act(targets, actions)` per policy step."""

    def __init__(self, job: Job, contract: Contract | None = None):
        self.job = job
        self.c = c = contract or from_metadata(job.meta)
        self.model, self.idx = build_scene(job.xml, c, job.course, job.lanes)
        self.data = mujoco.MjData(self.model)
        k, j = self.idx.count, c.num_joints
        self.rng = np.random.default_rng([job.seed, min(job.lanes)])
        lo, hi = self.model.jnt_range[self.idx.joint_id].transpose(2, 0, 1)  # [K, J] each
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        self.soft = (mid - SOFT_LIMIT * half, mid + SOFT_LIMIT * half)
        self.sensor = HeightMapSensor(c, RayCaster(c, self.model), k, self.rng, job.heightmap_noise)
        self.history = History(c, k)
        self.last_action = np.zeros((k, j))
        self.last_a_percep = np.zeros((k, j), np.float32)
        self.target_prev, self.target_new = np.zeros((k, j)), np.zeros((k, j))
        self.torque = np.zeros((k, j))
        self.fresh = np.ones(k, bool)
        if job.delay_steps is None:
            self.delay = self.rng.integers(0, c.max_delay_steps + 1, k)
        elif not 0 <= job.delay_steps <= c.max_delay_steps:
            raise ValueError(f"--delay-steps {job.delay_steps} is outside controller.json's action_delay range "
                             f"0 .. {c.max_delay_steps}")
        else:
            self.delay = np.full(k, job.delay_steps)
        self.spawn(np.ones(k, bool))
        mujoco.mj_forward(self.model, self.data)

    def spawn(self, mask: np.ndarray) -> None:
        """Robots in mask back to a spawn pose (the env's reset: xy jitter, yaw 0, scaled default joints, at rest)."""
        c, idx, d = self.c, self.idx, self.data
        k = int(mask.sum())
        rows = np.flatnonzero(mask)
        lanes = np.asarray(self.job.lanes)[rows]
        xy = self.rng.uniform(-SPAWN_XY, SPAWN_XY, (k, 2)) + np.stack([np.zeros(k), lanes * self.job.course.lane_width], 1)
        joints = np.clip(c.default_q * self.rng.uniform(*SPAWN_JOINTS, (k, c.num_joints)), *self.soft)
        for r, p, q in zip(rows, xy, joints):
            a = idx.root_qpos[r]
            d.qpos[a:a + 7] = [p[0], p[1], self.job.course.spawn_z + SPAWN_HEIGHT, 1.0, 0.0, 0.0, 0.0]
            d.qpos[idx.joint_qpos[r]] = q
            d.qvel[idx.root_dof[r] + np.arange(6)] = 0.0
            d.qvel[idx.joint_dof[r]] = 0.0
        self.target_prev[rows] = self.target_new[rows] = joints
        self.last_action[rows] = 0.0
        self.last_a_percep[rows] = 0.0
        self.fresh[rows] = True
        self.sensor.reset(mask)

    def state(self) -> RobotState:
        return RobotState(self.data.qpos, self.data.qvel, self.idx)

    def observe(self, dark: bool) -> tuple[RobotState, dict[str, np.ndarray]]:
        s = self.state()
        vx, vy, heading = self.job.command
        command = np.stack([np.full(len(s.yaw), vx), np.full(len(s.yaw), vy), heading_yaw_rate(self.c, heading, s.yaw)], 1)
        frame = proprio(self.c, s, command, self.last_action)
        history = self.history.push(frame, self.fresh)
        self.fresh[:] = False
        if dark:  # perception down: exactly zero, as the real lidar failure the policy was trained on
            heightmap = np.zeros((len(frame), len(self.c.grid)), np.float32)
        else:
            heightmap = self.sensor.update(self.data, s.pos, s.yaw)
        return s, {"proprio": frame, "proprio_history": history, "heightmap": heightmap,
                   "last_a_percep": self.last_a_percep}

    def act(self, targets: np.ndarray, actions: np.ndarray, a_percep: np.ndarray) -> np.ndarray:
        """One policy step: decimation x (PD with delay, mj_step). Returns [K] bool: robots reset for a fault."""
        c, idx, d = self.c, self.idx, self.data
        self.target_prev, self.target_new = self.target_new, targets.astype(np.float64)
        for sub in range(c.decimation):
            target = delayed_target(self.target_prev, self.target_new, self.delay, sub)
            self.torque = pd_torque(d.qpos[idx.joint_qpos], d.qvel[idx.joint_dof], target, c.kp, c.kd, c.torque_limits)
            d.ctrl[idx.actuator] = self.torque
            mujoco.mj_step(self.model, d)
        self.last_action = np.clip(actions, -c.clip_actions, c.clip_actions)  # what the env stores as last action
        self.last_a_percep = a_percep.astype(np.float32)
        v = d.qvel[np.concatenate([idx.root_dof[:, None] + np.arange(6), idx.joint_dof], axis=1)]
        q = d.qpos[np.concatenate([idx.root_qpos[:, None] + np.arange(7), idx.joint_qpos], axis=1)]
        fault = ~np.isfinite(v).all(1) | ~np.isfinite(q).all(1) | (np.abs(v).max(1) > FAULT_VELOCITY)
        if fault.any():
            self.spawn(fault)
            mujoco.mj_forward(self.model, d)
        return fault

    def forces(self, name: str) -> np.ndarray:
        adr = self.idx.sensor[name][:, None] + np.arange(3)
        return np.linalg.norm(self.data.sensordata[adr], axis=1)


def run(job: Job) -> dict[str, np.ndarray]:
    """The rollout: states [T + 1, K] (index 0 = spawn), decisions [T, K]."""
    shard = Shard(job)
    policy = load_policy(job.controller_dir, job.fmt)
    t_max, k = job.steps, shard.idx.count
    rec = {n: np.zeros((t_max + 1, k)) for n in ("x", "y", "z", "roll", "pitch", "forward_speed", "heightmap_absmax")}
    rec |= {n: np.zeros((t_max + 1, k), bool) for n in ("collision", "reset", "perception", "torque_saturated")}
    rec["feet_contact"] = np.zeros((t_max + 1, k, 4), bool)
    rec |= {n: np.zeros((t_max, k)) for n in ("a_blind_norm", "a_percep_norm")}
    limits = 0.99 * shard.c.torque_limits

    def record(t: int, s: RobotState, obs: dict, reset: np.ndarray | None) -> None:
        rec["x"][t], rec["y"][t], rec["z"][t] = s.pos.T
        rec["roll"][t], rec["pitch"][t] = s.roll, s.pitch
        rec["forward_speed"][t] = s.lin_vel_base[:, 0]
        rec["heightmap_absmax"][t] = np.abs(obs["heightmap"]).max(axis=1)
        rec["perception"][t] = not dark(t)
        rec["collision"][t] = (shard.forces("base_force") > COLLISION_FORCE) | (shard.forces("head_force") > COLLISION_FORCE)
        rec["feet_contact"][t] = np.stack([shard.forces(f"{f}_foot_force") for f in ("FL", "FR", "RL", "RR")], 1) \
            > FOOT_CONTACT_FORCE
        rec["torque_saturated"][t] = (np.abs(shard.torque) >= limits).any(axis=1)
        if reset is not None:
            rec["reset"][t] = reset

    dark = lambda t: job.drop_step is not None and t >= job.drop_step  # noqa: E731
    s, obs = shard.observe(dark(0))
    record(0, s, obs, None)
    for t in range(t_max):
        targets, actions, a_percep = policy(obs["proprio"], obs["proprio_history"], obs["heightmap"],
                                            obs["last_a_percep"])
        rec["a_blind_norm"][t] = np.linalg.norm(actions - a_percep, axis=1)
        rec["a_percep_norm"][t] = np.linalg.norm(a_percep, axis=1)
        fault = shard.act(targets, actions, a_percep)
        s, obs = shard.observe(dark(t + 1))
        record(t + 1, s, obs, fault)
    rec["lanes"] = np.asarray(job.lanes)
    rec["delay_steps"] = shard.delay
    return rec
