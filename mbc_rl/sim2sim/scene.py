"""One MjModel: a course and K Go2s from the project's MJCF side by side (robot i in lane i, prefix 'r<i>_').
Robot geoms have contype 0 / conaffinity 1 in the MJCF, so robots never touch each other, only the course; their
collision geoms move to geom group ROBOT_GROUP so the height-map rays (group 0) see the course alone."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mbc_rl.sim2sim.contract import Contract, check_model
from mbc_rl.sim2sim.courses import Course

ROBOT_GROUP = 3  # hidden from the rays, which read group 0 only
FEET = ("FL", "FR", "RL", "RR")
CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


def hide_robots_from_rays(model: mujoco.MjModel) -> None:
    """Every geom that is not the world's (the terrain) leaves group 0."""
    robot = (model.geom_bodyid != 0) & (model.geom_group == 0)
    model.geom_group[robot] = ROBOT_GROUP


@dataclass
class RobotIndex:
    """Addresses of K robots' state in one model, as [K] / [K, J] index arrays (joints in controller.json order)."""

    root_qpos: np.ndarray  # [K] free joint qpos address (x y z, then w x y z)
    root_dof: np.ndarray  # [K] free joint dof address (world linear velocity, then body angular velocity)
    joint_id: np.ndarray  # [K, J]
    joint_qpos: np.ndarray  # [K, J]
    joint_dof: np.ndarray  # [K, J]
    actuator: np.ndarray  # [K, J]
    sensor: dict[str, np.ndarray]  # name -> [K] sensordata address (3 values each)
    base_body: np.ndarray  # [K]

    @property
    def count(self) -> int:
        return len(self.root_qpos)


def robot_index(model: mujoco.MjModel, contract: Contract, prefixes: list[str]) -> RobotIndex:
    obj = mujoco.mjtObj
    rows = {k: [] for k in ("root_qpos", "root_dof", "joint_id", "joint_qpos", "joint_dof", "actuator", "base_body")}
    sensors = {f"{f}_foot_force": [] for f in FEET} | {"base_force": [], "head_force": []}
    for p in prefixes:
        check_model(contract, model, p)
        base = mujoco.mj_name2id(model, obj.mjOBJ_BODY, p + "base")
        if base < 0 or model.body_jntnum[base] != 1 or model.jnt_type[model.body_jntadr[base]] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"MJCF: body {p + 'base'!r} with a free joint expected")
        root = model.body_jntadr[base]
        joints = [mujoco.mj_name2id(model, obj.mjOBJ_JOINT, p + n) for n in contract.joint_order]
        rows["root_qpos"].append(model.jnt_qposadr[root])
        rows["root_dof"].append(model.jnt_dofadr[root])
        rows["joint_id"].append(joints)
        rows["joint_qpos"].append(model.jnt_qposadr[joints])
        rows["joint_dof"].append(model.jnt_dofadr[joints])
        trn = model.actuator_trnid[:, 0]
        rows["actuator"].append([int(np.flatnonzero(trn == j)[0]) for j in joints])
        rows["base_body"].append(base)
        for name in sensors:
            sid = mujoco.mj_name2id(model, obj.mjOBJ_SENSOR, p + name)
            if sid < 0:
                raise ValueError(f"MJCF: sensor {p + name!r} missing (resources/robots/go2/go2.xml has it)")
            sensors[name].append(model.sensor_adr[sid])
    return RobotIndex(**{k: np.asarray(v) for k, v in rows.items()}, sensor={k: np.asarray(v) for k, v in sensors.items()})


def configure(model: mujoco.MjModel, contract: Contract) -> None:
    """The physics settings of controller.json's 'sim' (the env's SimCfg)."""
    model.opt.timestep = contract.physics_dt
    model.opt.iterations = contract.solver_iterations
    model.opt.ls_iterations = contract.ls_iterations
    model.opt.cone = CONES[contract.cone]


def build_scene(xml: str, contract: Contract, course: Course, lanes: list[int]) -> tuple[mujoco.MjModel, RobotIndex]:
    """The course's boxes for `lanes` and one robot per lane, standing at the lane centre, x = 0."""
    spec = mujoco.MjSpec()
    spec.option.timestep = contract.physics_dt  # the robot file's own values: attach keeps the parent's
    spec.option.iterations, spec.option.ls_iterations = contract.solver_iterations, contract.ls_iterations
    course.add_to_spec(spec, min(lanes), max(lanes) + 1)
    for lane in lanes:
        robot = mujoco.MjSpec.from_file(xml)
        frame = spec.worldbody.add_frame(pos=[0.0, course.lane_y(lane), course.spawn_z + 0.42])
        frame.attach_body(robot.body("base"), f"r{lane}_", "")
    model = spec.compile()
    configure(model, contract)
    hide_robots_from_rays(model)
    return model, robot_index(model, contract, [f"r{lane}_" for lane in lanes])
