"""Proprioception from the C MuJoCo state by controller.json's 'proprio_terms', the proprio history and the heading
controller's yaw-rate command, for K robots at once (numpy, float64 inside, float32 out)."""

from __future__ import annotations

import numpy as np

from mbc_rl.sim2sim.contract import Contract
from mbc_rl.sim2sim.scene import RobotIndex

GRAVITY = np.array([0.0, 0.0, -1.0])  # a unit vector: the 'projected_gravity' term is a direction, not m/s^2


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors v [K, 3] (or [3]) into the frames of quaternions q [K, 4] (w, x, y, z)."""
    w, xyz = q[:, :1], q[:, 1:]
    v = np.broadcast_to(v, xyz.shape)
    t = 2.0 * np.cross(xyz, v)
    return v - w * t + np.cross(xyz, t)


def roll_pitch_yaw(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w, x, y, z = q.T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def wrap_to_pi(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + np.pi, 2.0 * np.pi) - np.pi


def heading_yaw_rate(contract: Contract, heading: np.ndarray | float, yaw: np.ndarray) -> np.ndarray:
    """controller.json 'command.heading_controller': the yaw rate the policy was trained to follow."""
    lim = contract.yaw_rate_limit
    return np.clip(contract.heading_stiffness * wrap_to_pi(heading - yaw), -lim, lim)


class RobotState:
    """The K robots' state read from qpos / qvel (copies: later physics steps do not change them)."""

    def __init__(self, qpos: np.ndarray, qvel: np.ndarray, idx: RobotIndex):
        r, v = idx.root_qpos[:, None], idx.root_dof[:, None]
        self.pos = qpos[r + np.arange(3)]
        self.quat = qpos[r + 3 + np.arange(4)]
        self.lin_vel_world = qvel[v + np.arange(3)]
        self.ang_vel = qvel[v + 3 + np.arange(3)]  # a free joint's angular velocity is in the body frame
        self.q = qpos[idx.joint_qpos]
        self.qd = qvel[idx.joint_dof]
        self.roll, self.pitch, self.yaw = roll_pitch_yaw(self.quat)

    @property
    def lin_vel_base(self) -> np.ndarray:
        return quat_rotate_inverse(self.quat, self.lin_vel_world)


def proprio(contract: Contract, s: RobotState, command: np.ndarray, last_action: np.ndarray) -> np.ndarray:
    """[K, 45] float32: the terms in controller.json order, scaled, clipped to +-observation_clip.
    command [K, 3] = (v_x, v_y, yaw rate) unscaled; last_action [K, J] = clip(actions, +-clip_actions) of t-1."""
    sc = contract.scales
    frame = np.concatenate([
        s.ang_vel * sc["base_ang_vel"],
        quat_rotate_inverse(s.quat, GRAVITY) * sc["projected_gravity"],
        command * sc["command"],
        (s.q - contract.default_q) * sc["joint_pos"],
        s.qd * sc["joint_vel"],
        last_action * sc["last_action"],
    ], axis=1)
    if frame.shape[1] != contract.proprio_dim:
        raise ValueError(f"proprio has {frame.shape[1]} values, controller.json's inputs.proprio {contract.proprio_dim}")
    return np.clip(frame, -contract.obs_clip, contract.obs_clip).astype(np.float32)


class History:
    """The last H proprio frames, oldest first; a robot's first frame fills every slot."""

    def __init__(self, contract: Contract, count: int):
        self.frames = np.zeros((count, contract.history_length, contract.proprio_dim), np.float32)

    def push(self, frame: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """frame [K, D]; fresh [K] bool (an episode start). Returns [K, H * D]."""
        shifted = np.concatenate([self.frames[:, 1:], frame[:, None]], axis=1)
        self.frames = np.where(fresh[:, None, None], frame[:, None], shifted)
        return self.frames.reshape(len(frame), -1)
