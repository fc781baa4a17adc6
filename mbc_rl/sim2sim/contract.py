"""controller.json (version 2, validated by mbc_rl.export.read_metadata) turned into the arrays the C MuJoCo loop
uses, and checked against the MJCF: every joint of joint_order must exist and be driven by a motor."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# the proprio terms this code builds, in order; a controller.json listing others needs a new observe.py
PROPRIO_TERMS = ("base_ang_vel", "projected_gravity", "command", "joint_pos", "joint_vel", "last_action")


class ContractError(ValueError):
    """controller.json does not fit the MJCF or this runner."""


@dataclass
class Contract:
    joint_order: list[str]
    default_q: np.ndarray  # [J]
    action_scale: float
    clip_actions: float
    kp: float
    kd: float
    torque_limits: np.ndarray  # [J]
    physics_dt: float
    decimation: int
    solver_iterations: int
    ls_iterations: int
    cone: str
    max_delay_steps: int
    obs_clip: float
    scales: dict[str, np.ndarray]  # per proprio term
    history_length: int
    heading_stiffness: float
    yaw_rate_limit: float
    grid: np.ndarray  # [P, 2] yaw-frame points, row-major, x the slow axis
    nominal_height: float
    map_clip: float
    map_scale: float
    map_period_s: float
    noise: dict
    proprio_dim: int

    @property
    def policy_dt(self) -> float:
        return self.physics_dt * self.decimation

    @property
    def num_joints(self) -> int:
        return len(self.joint_order)


def from_metadata(meta: dict) -> Contract:
    names = [t["name"] for t in meta["proprio_terms"]]
    if tuple(names) != PROPRIO_TERMS:
        raise ContractError(f"controller.json: field 'proprio_terms' lists {names}; this runner builds "
                            f"{list(PROPRIO_TERMS)} (fix: export with this repository's mbc_rl.export)")
    hm, sim, pd = meta["heightmap"], meta["sim"], meta["pd"]
    xs = hm["x_range"][0] + hm["spacing"] * np.arange(hm["nx"])
    ys = hm["y_range"][0] + hm["spacing"] * np.arange(hm["ny"])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    delay = meta["action_delay"]
    return Contract(
        joint_order=list(meta["joint_order"]), default_q=np.asarray(meta["default_joint_pos"], np.float64),
        action_scale=float(meta["action_scale"]), clip_actions=float(meta["clip_actions"]),
        kp=float(pd["kp"]), kd=float(pd["kd"]), torque_limits=np.asarray(pd["torque_limits"], np.float64),
        physics_dt=float(sim["physics_dt_s"]), decimation=int(sim["decimation"]),
        solver_iterations=int(sim["solver_iterations"]), ls_iterations=int(sim["ls_iterations"]), cone=sim["cone"],
        max_delay_steps=int(round(delay["range_s"][1] / delay["unit_s"])), obs_clip=float(meta["observation_clip"]),
        scales={t["name"]: np.asarray(t["scale"], np.float64) for t in meta["proprio_terms"]},
        history_length=int(meta["history"]["length"]),
        heading_stiffness=float(meta["command"]["heading_controller"]["stiffness"]),
        yaw_rate_limit=float(meta["command"]["heading_controller"]["limit"]),
        grid=np.stack([gx.ravel(), gy.ravel()], axis=1), nominal_height=float(hm["nominal_height"]),
        map_clip=float(hm["clip"]), map_scale=float(hm["scale"]), map_period_s=float(hm["update_period_s"]),
        noise=dict(hm["noise"]), proprio_dim=int(meta["inputs"]["proprio"]["shape"][-1]),
    )


def check_model(contract: Contract, model: mujoco.MjModel, prefix: str = "") -> None:
    """Every joint of the contract's joint_order is a hinge of the MJCF driven by one motor."""
    for name in contract.joint_order:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + name)
        if jid < 0:
            raise ContractError(f"controller.json: field 'joint_order' names {name!r}, which the MJCF lacks "
                                f"(joints: {[model.joint(i).name for i in range(model.njnt)][:14]} ...)")
        if not np.any((model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) & (model.actuator_trnid[:, 0] == jid)):
            raise ContractError(f"MJCF: joint {prefix + name!r} of joint_order has no motor")
