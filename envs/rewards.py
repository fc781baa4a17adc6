"""The paper's reward terms (table "Reward Functions"), one `_reward_<name>` function each.

Each function reads a `RewardState` (plain tensors, so a test can build one by hand) and returns
the unscaled value per env; `RewardManager` multiplies by weight * policy dt and keeps the
per-term episode sums that the runner logs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from configs.env import RewardCfg


@dataclass
class RewardState:
    base_lin_vel: torch.Tensor  # [N, 3] base frame
    base_ang_vel: torch.Tensor  # [N, 3] base frame
    projected_gravity: torch.Tensor  # [N, 3]
    commands: torch.Tensor  # [N, 3] (v_x, v_y, yaw rate)
    joint_pos: torch.Tensor  # [N, 12]
    joint_vel: torch.Tensor  # [N, 12]
    last_joint_vel: torch.Tensor  # [N, 12]
    default_joint_pos: torch.Tensor  # [12]
    soft_joint_limits: torch.Tensor  # [12, 2]
    actions: torch.Tensor  # [N, 12]
    last_actions: torch.Tensor  # [N, 12]
    torques: torch.Tensor  # [N, 12]
    last_torques: torch.Tensor  # [N, 12]
    foot_forces: torch.Tensor  # [N, 4, 3] world frame
    base_force: torch.Tensor  # [N, 3]
    head_force: torch.Tensor  # [N, 3]
    terminated: torch.Tensor  # [N] bool, failures only (not time-outs)
    dt: float  # policy step, s
    touchdown: torch.Tensor | None = None  # [N, 4] bool: the foot lands this step (feet_air_time only)
    air_time: torch.Tensor | None = None  # [N, 4] s the foot has been in the air, this step included
    foot_clearance: torch.Tensor | None = None  # [N, 4] m from each foot to the ground below it (feet_clearance only)
    foot_speed_xy: torch.Tensor | None = None  # [N, 4] m/s horizontal foot speed over the last step (feet_clearance)
    lin_vel_heading_xy: torch.Tensor | None = None  # [N, 2] world xy velocity in the heading target's frame
    feet_at_edge: torch.Tensor | None = None  # [N, 4] bool: a foot in contact at a drop's rim (feet_edge only)


HIP_JOINTS = slice(0, 12, 3)  # FL, FR, RL, RR hips; a slice, not a list: list indexing copies to the device


def _reward_tracking_lin_vel(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    vel = s.lin_vel_heading_xy if cfg.tracking_frame == "heading" else s.base_lin_vel[:, :2]
    err = torch.sum(torch.square(s.commands[:, :2] - vel), dim=1)
    return torch.exp(-err / (2.0 * cfg.tracking_sigma))  # the table's exp(-|.|^2 / 2 sigma)


def _reward_tracking_ang_vel(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    err = torch.square(s.commands[:, 2] - s.base_ang_vel[:, 2])
    return torch.exp(-err / cfg.tracking_sigma)


def _reward_lin_vel_z(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.square(s.base_lin_vel[:, 2])


def _reward_ang_vel_xy(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square(s.base_ang_vel[:, :2]), dim=1)


def _reward_orientation(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    # |g|^2 of the full projected gravity is always 1: the tilt lives in its xy part.
    return torch.sum(torch.square(s.projected_gravity[:, :2]), dim=1)


def _reward_dof_acc(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square((s.joint_vel - s.last_joint_vel) / s.dt), dim=1)


def _reward_collision(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    # Bodies in contact (base, head), not newtons: -20 x N would swamp every other term.
    base = torch.norm(s.base_force, dim=1) > cfg.collision_force_threshold
    head = torch.norm(s.head_force, dim=1) > cfg.collision_force_threshold
    return base.float() + head.float()


def _reward_action_rate(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square(s.actions - s.last_actions), dim=1)


def _reward_delta_torques(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square(s.torques - s.last_torques), dim=1)


def _reward_torques(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square(s.torques), dim=1)


def _reward_hip_pos(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    hips = s.joint_pos[:, HIP_JOINTS] - s.default_joint_pos[HIP_JOINTS]
    return torch.sum(torch.square(hips), dim=1)


def _reward_dof_error(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return torch.sum(torch.square(s.joint_pos - s.default_joint_pos), dim=1)


def _reward_feet_stumble(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    horizontal = torch.norm(s.foot_forces[:, :, :2], dim=2)
    vertical = torch.abs(s.foot_forces[:, :, 2])
    return torch.any(horizontal > cfg.stumble_ratio * vertical, dim=1).float()


def _reward_feet_air_time(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    # (ours) long swings pay at touchdown, only under a walking command: standing still is not penalised
    swing = torch.sum((s.air_time - cfg.air_time_target) * s.touchdown.float(), dim=1)
    return swing * (torch.norm(s.commands[:, :2], dim=1) > 0.1).float()


def _reward_feet_clearance(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    # (ours) a foot that moves while lower than the target pays for the shortfall: stance feet (speed 0) pay nothing
    shortfall = (cfg.swing_height_target - s.foot_clearance).clamp(min=0.0)
    return torch.sum(shortfall * s.foot_speed_xy, dim=1)


def _reward_feet_edge(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    # (ours, extreme-parkour's) a foot standing on a rim slips in: pay for each one, each step
    return s.feet_at_edge.float().sum(dim=1)


def _reward_termination(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    return s.terminated.float()


def _reward_dof_pos_limits(s: RewardState, cfg: RewardCfg) -> torch.Tensor:
    below = (s.soft_joint_limits[:, 0] - s.joint_pos).clamp(min=0.0)
    above = (s.joint_pos - s.soft_joint_limits[:, 1]).clamp(min=0.0)
    return torch.sum(below + above, dim=1)


class RewardManager:
    """Sums the non-zero terms of `cfg.scales`, each times weight * dt, and keeps episode sums."""

    def __init__(self, cfg: RewardCfg, dt: float, num_envs: int, device: torch.device):
        self.cfg = cfg
        self.dt = dt
        self.scales = {name: w * dt for name, w in asdict(cfg.scales).items() if w != 0.0}
        missing = [n for n in self.scales if f"_reward_{n}" not in globals()]
        if missing:
            raise KeyError(f"reward weights without a _reward_<name> function: {missing}")
        if not self.scales:
            raise ValueError("every reward weight is zero (fix: give at least one term of RewardCfg.scales a weight)")
        if cfg.tracking_frame not in ("base", "heading"):
            raise ValueError(f"rewards.tracking_frame must be 'base' or 'heading', got {cfg.tracking_frame!r}")
        self.functions = {n: globals()[f"_reward_{n}"] for n in self.scales}
        self._termination = list(self.scales).index("termination") if "termination" in self.scales else None
        # one [N, K] running sum and one [K] total (dicts of views by name): a few ops per step, not a few per term
        self._scale_vec = torch.tensor(list(self.scales.values()), device=device)
        self._sums = torch.zeros(num_envs, len(self.scales), device=device)
        self._finished = torch.zeros(len(self.scales), device=device)
        self.episode_sums = {n: self._sums[:, k] for k, n in enumerate(self.scales)}
        self.finished_sums = {n: self._finished[k] for k, n in enumerate(self.scales)}
        self.finished_count = torch.zeros((), device=device)

    def terms(self, s: RewardState) -> torch.Tensor:
        """[N, K] each weighted term (weight * value * dt) in the order of `scales`, kept nowhere."""
        return torch.stack([fn(s, self.cfg) for fn in self.functions.values()], dim=1) * self._scale_vec

    def compute(self, s: RewardState) -> torch.Tensor:
        terms = self.terms(s)
        self._sums += terms
        return self.total(terms)

    def total(self, terms: torch.Tensor) -> torch.Tensor:
        """[N] the step's reward from `terms` [N, K]: their sum, clipped if `only_positive_rewards`."""
        total = terms.sum(dim=1)
        if self.cfg.only_positive_rewards:
            # legged_gym: the clip keeps every living step's reward >= 0, so ending an episode can never pay; the
            # termination penalty is added after it, so a fall still costs
            fall = terms[:, self._termination] if self._termination is not None else 0.0
            total = (total - fall).clamp(min=0.0) + fall
        return total

    def finish_episodes(self, done: torch.Tensor) -> None:
        """Move the running sums of the envs where `done` [N] is set into the finished-episode totals."""
        d = done.float()
        self._finished += (self._sums * d[:, None]).sum(dim=0)
        self._sums.mul_(1.0 - d[:, None])
        self.finished_count += d.sum()

    def episode_log(self, episode_length_s: float) -> dict[str, torch.Tensor]:
        """Mean per-second episode sums over the episodes finished since the last call (device tensors)."""
        count = self.finished_count.clamp(min=1.0)
        means = self._finished / count / episode_length_s
        log = {f"/Episode_Reward/{n}": means[k] for k, n in enumerate(self.scales)}
        self._finished.zero_()
        self.finished_count.zero_()
        return log
