"""Closed-loop rollouts of the MBC controller for play and evaluation: the protocol env, facing +x, the height-map
drop, and a recorder that keeps every robot's trajectory as tensors on the env's device.

Protocol env (both play and eval): x command 1 m/s, no lateral command, heading target 0 (world +x, with the env's
heading controller); every robot spawns in row 0 of its column and faces +x; no pushes; the env never terminates a
robot (roll/pitch limit out of reach, no base-contact termination, no time-out inside the rollout) so a fall stays
visible in the trajectory and the metrics apply the paper's rules (mbc_rl/metrics.py). A reset the env still does
(a simulator fault) is recorded and ends that robot's valid trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable

import torch

from configs import terrain as layouts
from configs.overrides import apply_overrides
from configs.terrain import STAGE2_MIX, TerrainCfg
from mbc_rl.controller import MbcController

COMMAND_X = 1.0  # m/s: the paper's comparison protocol ("desired x velocity was set to 1m/s")
NEVER_TILT = 10.0  # rad: beyond any roll/pitch, so the env itself never ends an episode on a fall


STAIR_RISE = 0.13  # m: the "Comparison" caption's stairs (tread 0.31 m)
STAIRS = ("stairs", "stairs_down")  # the play layouts a stair rise applies to
MAX_STAIR_RISE = 0.3  # m: a sanity bound, twice the training range's highest riser (0.15 m)


def play_terrain(name: str, stair_rise: float | None = None) -> TerrainCfg:
    """The layouts play.py offers: the paper's evaluation terrains, a stage-2 mix and flat ground; `stair_rise`
    (stairs and stairs_down only) replaces the protocol's 0.13 m riser, e.g. to find the highest one it climbs."""
    if stair_rise is not None and name not in STAIRS:
        raise ValueError(f"a stair rise applies to the stairs terrains, not {name!r} (fix: --terrain stairs)")
    if stair_rise is not None and not 0.0 < stair_rise <= MAX_STAIR_RISE:
        raise ValueError(f"stair rise {stair_rise} m is outside (0, {MAX_STAIR_RISE}] (the protocol's is {STAIR_RISE})")
    rise = STAIR_RISE if stair_rise is None else stair_rise
    if name == "mixed":
        # the stage-2 mix on 3 rows (difficulty 0, 0.5, 1): walking +x from row 0 meets harder tiles
        return TerrainCfg(mix=dict(STAGE2_MIX), num_rows=3, num_cols=10)
    table = {
        "stairs": lambda: layouts.stairs(width=0.31, height=rise, direction="up"),
        "stairs_down": lambda: layouts.stairs(width=0.31, height=rise, direction="down"),
        "discrete": lambda: layouts.discrete(max_height=0.15),
        "gap": lambda: layouts.gap(0.45),
        "pit": lambda: layouts.pit(0.40),
        "pillars": lambda: layouts.pillars(0.5, 1.5),
        "flat": layouts.flat,
    }
    if name not in table:
        raise ValueError(f"unknown terrain {name!r}; choose from {', '.join([*table, 'mixed'])}")
    return table[name]()


def protocol_env_cfg(task: str, terrain: TerrainCfg, steps: int, drop_step: int | None = None, stage: int = 2,
                     overrides: dict | None = None):
    """The env config of a rollout of `steps` policy steps; `drop_step`: the first step whose height map is zero."""
    import envs

    cfg = envs.make_env_cfg(task, stage=stage)
    cfg.terrain = terrain
    dt = cfg.sim.dt * cfg.sim.decimation
    base = {
        "terrain.curriculum": True, "terrain.max_init_level": 0,  # every robot starts in row 0 and stays there
        "commands.lin_vel_x": (COMMAND_X, COMMAND_X), "commands.lin_vel_y": (0.0, 0.0),
        "commands.heading_command": True, "commands.heading": (0.0, 0.0),
        "randomization.push_vel_xy": 0.0, "init_state.yaw_range": (0.0, 0.0),  # every robot faces +x
        "termination.max_roll": NEVER_TILT, "termination.max_pitch": NEVER_TILT, "termination.base_contact": False,
        "termination.episode_length_s": (steps + 1) * dt + 1.0,
    }
    if drop_step is not None:
        # the env's own schedule darkens the map from episode time drop_step * dt (half a step early against
        # float round-off); rollout() also flips the permanent switch, so a fault reset cannot bring it back
        base.update({"perception_failure.mode": "from_time", "perception_failure.off_time_s": (drop_step - 0.5) * dt})
    return apply_overrides(cfg, {**base, **(overrides or {})})


def make_protocol_env(task: str, num_envs: int, device: str, terrain: TerrainCfg, steps: int,
                      drop_step: int | None = None, stage: int = 2, overrides: dict | None = None):
    import envs

    cfg = protocol_env_cfg(task, terrain, steps, drop_step, stage, overrides)
    return envs.make_env(task, num_envs=num_envs, device=device, cfg=cfg)


@dataclass
class Trajectory:
    """A rollout of N robots over T steps. States are [T + 1, N] (index 0 = the spawn, t = after t steps); the
    controller's outputs are [T, N] (index t = computed from the observation at t)."""

    dt: float
    x: torch.Tensor
    y: torch.Tensor
    z: torch.Tensor
    roll: torch.Tensor
    pitch: torch.Tensor
    forward_speed: torch.Tensor  # base-frame x velocity (m/s)
    command_x: torch.Tensor
    collision: torch.Tensor  # bool: base or head contact force above the env's collision threshold
    reset: torch.Tensor  # bool: the env reset this robot during step t (index 0 is False)
    heightmap_absmax: torch.Tensor  # max |h| of the map in the observation at t (0 exactly when dark)
    perception: torch.Tensor  # bool: the env's perception switch/schedule at t
    a_blind_norm: torch.Tensor  # [T, N] L2 norm of the blind action
    a_percep_norm: torch.Tensor  # [T, N] L2 norm of the perceptive action
    recon_error: torch.Tensor  # [T, N] VAE error E of the map the controller saw
    familiar: torch.Tensor  # [T, N] bool: E <= tau
    origin: torch.Tensor  # [N, 3] spawn tile centres
    qpos: torch.Tensor | None = None  # [T + 1, nq] of the recorded robot (for the video)
    foot_clearance: torch.Tensor | None = None  # [T + 1, N, 4] foot sphere bottom above the ground below it (m)
    feet_contact: torch.Tensor | None = None  # [T + 1, N, 4] bool: foot contact force above the env's contact force
    torque_saturated: torch.Tensor | None = None  # [T + 1, N] bool: some joint at 99 % of its torque limit

    @property
    def steps(self) -> int:
        return self.x.shape[0] - 1

    def to(self, device: str | torch.device) -> Trajectory:
        return Trajectory(**{f.name: v.to(device) if isinstance(v := getattr(self, f.name), torch.Tensor) else v
                             for f in fields(self)})


class _Recorder:
    def __init__(self, env, steps: int, record_env: int | None) -> None:
        n, dev = env.num_envs, env.device
        state = lambda dtype=torch.float32: torch.zeros(steps + 1, n, dtype=dtype, device=dev)  # noqa: E731
        decision = lambda dtype=torch.float32: torch.zeros(steps, n, dtype=dtype, device=dev)  # noqa: E731
        self.states = {k: state() for k in ("x", "y", "z", "roll", "pitch", "forward_speed", "command_x",
                                            "heightmap_absmax")}
        self.states.update({k: state(torch.bool) for k in ("collision", "reset", "perception")})
        self.decisions = {k: decision() for k in ("a_blind_norm", "a_percep_norm", "recon_error")}
        self.decisions["familiar"] = decision(torch.bool)
        self.record_env = record_env
        self.qpos = torch.zeros(steps + 1, env.sim.qpos.shape[1], device=dev) if record_env is not None else None
        self.foot_clearance = torch.zeros(steps + 1, n, 4, device=dev)
        self.feet_contact = torch.zeros(steps + 1, n, 4, dtype=torch.bool, device=dev)
        self.torque_saturated = torch.zeros(steps + 1, n, dtype=torch.bool, device=dev)
        self.threshold = env.cfg.rewards.collision_force_threshold
        self.contact_force = env.cfg.rewards.foot_contact_force
        self.torque_limits = 0.99 * torch.tensor(env.cfg.control.torque_limits, device=dev)

    def state(self, t: int, env, obs, reset: torch.Tensor | None = None) -> None:
        s = self.states
        s["x"][t], s["y"][t], s["z"][t] = env.base_pos[:, 0], env.base_pos[:, 1], env.base_pos[:, 2]
        s["roll"][t], s["pitch"][t] = env.roll, env.pitch
        s["forward_speed"][t] = env.base_lin_vel[:, 0]
        s["command_x"][t] = env.commands[:, 0]
        s["collision"][t] = (torch.norm(env.base_force, dim=1) > self.threshold) | \
            (torch.norm(env.head_force, dim=1) > self.threshold)
        if reset is not None:
            s["reset"][t] = reset
        s["heightmap_absmax"][t] = obs["heightmap"].abs().amax(dim=1)
        s["perception"][t] = env.perception.available
        self.foot_clearance[t] = env.foot_clearance()
        self.feet_contact[t] = torch.norm(env.foot_forces, dim=2) > self.contact_force
        self.torque_saturated[t] = (env.sim.torques.abs() >= self.torque_limits).any(dim=1)
        if self.qpos is not None:
            self.qpos[t] = env.sim.qpos[self.record_env]

    def decision(self, t: int, step) -> None:
        d = self.decisions
        d["a_blind_norm"][t] = torch.norm(step.a_blind, dim=1)
        d["a_percep_norm"][t] = torch.norm(step.a_percep, dim=1)
        d["recon_error"][t] = step.recon_error
        d["familiar"][t] = step.familiar

    def trajectory(self, env) -> Trajectory:
        return Trajectory(dt=env.dt, **self.states, **self.decisions, origin=env.origins.clone(), qpos=self.qpos,
                          foot_clearance=self.foot_clearance, feet_contact=self.feet_contact,
                          torque_saturated=self.torque_saturated)


def rollout(env, controller: MbcController, steps: int, drop_step: int | None = None, record_env: int | None = None,
            on_step: Callable[[int, object], None] | None = None, percep_off_at_drop: bool = False) -> Trajectory:
    """Run the controller for `steps` policy steps; from `drop_step` on every observation's height map is zero
    (the env must have been built with the same drop_step, see protocol_env_cfg), and with `percep_off_at_drop`
    the perceptive agent's action is zero too, so the blind agent walks alone."""
    obs = env.get_observations()
    controller.check_obs(obs)
    controller.begin(env.num_envs)
    rec = _Recorder(env, steps, record_env)
    if drop_step is not None and drop_step <= 0:
        env.set_heightmap_available(torch.zeros(env.num_envs, dtype=torch.bool, device=env.device))
        controller.percep_scale = 0.0 if percep_off_at_drop else 1.0
    rec.state(0, env, obs)
    for t in range(steps):
        out = controller.act(obs)
        rec.decision(t, out)
        if drop_step is not None and t + 1 == drop_step:
            # the observation this step returns is the first dark one; the switch keeps it dark for good
            env.set_heightmap_available(torch.zeros(env.num_envs, dtype=torch.bool, device=env.device))
            controller.percep_scale = 0.0 if percep_off_at_drop else 1.0
        obs, _, dones, _ = env.step(out.actions)
        controller.reset_envs(dones)
        rec.state(t + 1, env, obs, reset=dones.bool())
        if on_step is not None:
            on_step(t + 1, env)
    return rec.trajectory(env)
