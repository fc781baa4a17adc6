"""MuJoCo-Warp model and data for many Go2 worlds: torch views, the PD controller with action
delay as a warp kernel, and the decimation loop captured in one CUDA graph.

Every tensor here shares memory with a warp array (zero copy): writing a torch view writes the
simulator's state, and nothing crosses to the host inside `step()`.
"""

from __future__ import annotations

from contextlib import contextmanager

import mujoco
import mujoco_warp as mjw
import torch
import warp as wp

wp.config.quiet = True  # kernel-cache chatter would bury the training log
wp.config.log_level = wp.LOG_WARNING

from configs.env import ControlCfg, SimCfg

# Per-world copies of these model fields carry the domain randomization (mass, CoM, friction).
BATCHED_MODEL_FIELDS = ("body_mass", "body_ipos", "geom_friction")

# mujoco_warp overflow bits -> the config field that fixes them.
OVERFLOW_FIXES = {
    mjw._src.types.OverflowType.NEFC: "sim.njmax",
    mjw._src.types.OverflowType.BROADPHASE: "sim.nconmax",
    mjw._src.types.OverflowType.NARROWPHASE: "sim.nconmax",
    mjw._src.types.OverflowType.CCD: "sim.nconmax",
    # on 0.02 m cells a fallen robot's base box lying on the ground meets > 50 prisms: the first 50 hold it up
    mjw._src.types.OverflowType.HFIELD: "none needed for fallen robots (their base box lies on > 50 hfield prisms); "
                                        "else terrain.horizontal_scale (coarser) or smaller robot collision geoms",
    mjw._src.types.OverflowType.NJMAX_NNZ: "sim.njmax",
}


@wp.kernel
def pd_torque_kernel(
    qpos: wp.array2d[float],
    qvel: wp.array2d[float],
    target_prev: wp.array2d[float],
    target_new: wp.array2d[float],
    delay_steps: wp.array[int],
    substep: int,
    kp: wp.array2d[float],
    kd: wp.array2d[float],
    strength: wp.array2d[float],
    torque_limit: wp.array[float],
    ctrl: wp.array2d[float],
    torque: wp.array2d[float],
):
    world, j = wp.tid()
    # Action delay: the first `delay_steps` sub-steps still track the previous policy target.
    target = target_new[world, j]
    if substep < delay_steps[world]:
        target = target_prev[world, j]
    q = qpos[world, 7 + j]
    qd = qvel[world, 6 + j]
    tau = strength[world, j] * (kp[world, j] * (target - q) - kd[world, j] * qd)
    lim = torque_limit[j]
    tau = wp.clamp(tau, -lim, lim)
    ctrl[world, j] = tau
    torque[world, j] = tau


class Simulator:
    """`num_envs` copies of one MuJoCo model stepped together on a warp device."""

    def __init__(self, mjm: mujoco.MjModel, num_envs: int, device: str, cfg: SimCfg, control: ControlCfg):
        self.mjm = mjm
        self.num_envs = num_envs
        self.cfg = cfg
        self.torch_device = torch.device(device)
        self.wp_device = wp.get_device("cpu" if self.torch_device.type == "cpu" else f"cuda:{self.torch_device.index or 0}")
        self.num_joints = mjm.nu
        mjm.opt.timestep = cfg.dt
        mjm.opt.iterations = cfg.solver_iterations
        mjm.opt.ls_iterations = cfg.ls_iterations
        cones = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
        if cfg.cone not in cones:
            raise ValueError(f"sim.cone must be one of {list(cones)}, got {cfg.cone!r}")
        mjm.opt.cone = cones[cfg.cone]
        with wp.ScopedDevice(self.wp_device):
            self.model = mjw.put_model(mjm, batch_sizes={f: num_envs for f in BATCHED_MODEL_FIELDS})
            self.model.opt.warn_overflow = 0  # no per-kernel printf floods: overflow_report() names the fix
            self.data = mjw.make_data(mjm, nworld=num_envs, nconmax=cfg.nconmax, njmax=cfg.njmax)
            n, j = num_envs, self.num_joints
            self._target_prev = wp.zeros((n, j), dtype=float)
            self._target_new = wp.zeros((n, j), dtype=float)
            self._delay = wp.zeros(n, dtype=int)
            self._kp = wp.zeros((n, j), dtype=float)
            self._kd = wp.zeros((n, j), dtype=float)
            self._strength = wp.ones((n, j), dtype=float)
            self._limits = wp.array(list(control.torque_limits), dtype=float)
            self._torque = wp.zeros((n, j), dtype=float)

        view = wp.to_torch
        self.qpos, self.qvel, self.ctrl = view(self.data.qpos), view(self.data.qvel), view(self.data.ctrl)
        self.sensordata = view(self.data.sensordata)
        self.geom_xpos = view(self.data.geom_xpos)
        self.qacc, self.qacc_warmstart = view(self.data.qacc), view(self.data.qacc_warmstart)
        self.qfrc_applied, self.time = view(self.data.qfrc_applied), view(self.data.time)
        self.qpos0 = torch.as_tensor(mjm.qpos0, dtype=torch.float32, device=self.torch_device)
        self.overflow = view(self.data.overflow)
        self.last_overflow_worlds: dict[str, float] = {}  # overflow name -> share of worlds at the last report
        self.body_mass, self.body_ipos = view(self.model.body_mass), view(self.model.body_ipos)
        self.geom_friction = view(self.model.geom_friction)
        self.target_prev, self.target_new = view(self._target_prev), view(self._target_new)
        self.delay_steps = view(self._delay)
        self.kp, self.kd, self.motor_strength = view(self._kp), view(self._kd), view(self._strength)
        self.torques = view(self._torque)
        self.kp.fill_(control.kp)
        self.kd.fill_(control.kd)
        # Nominal values the randomization scales from (row 0 is the XML's model).
        self.default_body_mass = self.body_mass[0].clone()
        self.default_body_ipos = self.body_ipos[0].clone()
        self.default_geom_friction = self.geom_friction[0].clone()
        self._graph = None
        self._use_graph = cfg.use_cuda_graph and self.wp_device.is_cuda

    # --- stepping -----------------------------------------------------------------------------
    def _substeps(self) -> None:
        for k in range(self.cfg.decimation):
            wp.launch(
                pd_torque_kernel,
                dim=(self.num_envs, self.num_joints),
                inputs=[self.data.qpos, self.data.qvel, self._target_prev, self._target_new, self._delay, k,
                        self._kp, self._kd, self._strength, self._limits],
                outputs=[self.data.ctrl, self._torque],
            )
            mjw.step(self.model, self.data)

    @contextmanager
    def _on_sim_stream(self):
        """Run warp work ordered after torch's queued writes, and torch's later reads after it."""
        with wp.ScopedDevice(self.wp_device):
            if not self.wp_device.is_cuda:
                yield None
                return
            torch_stream = wp.stream_from_torch(torch.cuda.current_stream(self.torch_device))
            sim_stream = wp.get_stream(self.wp_device)
            sim_stream.wait_stream(torch_stream)
            yield sim_stream
            torch_stream.wait_stream(sim_stream)

    def step(self) -> None:
        """One policy step: `decimation` PD + physics sub-steps, with no host synchronisation."""
        if self._use_graph and self._graph is None:
            torch.cuda.synchronize(self.torch_device)
            with wp.ScopedDevice(self.wp_device):
                self._substeps()  # this step runs eagerly and compiles every kernel before capture
                wp.synchronize_device(self.wp_device)
                with wp.ScopedCapture(device=self.wp_device) as capture:
                    self._substeps()  # recorded, not executed
            self._graph = capture.graph
            return
        with self._on_sim_stream() as stream:
            if self._graph is not None:
                wp.capture_launch(self._graph, stream=stream)
            else:
                self._substeps()

    def reset_worlds(self, env_ids: torch.Tensor) -> None:
        """Reset every simulator state of the given worlds to the model defaults (qpos0, zero velocity)."""
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.torch_device)
        mask[env_ids] = True
        self.reset_worlds_masked(mask)

    def reset_worlds_masked(self, mask: torch.Tensor) -> None:
        """As `reset_worlds`, for a boolean mask [num_envs]: no host read of which worlds.

        Torch writes of the state that carries over between steps (what `mujoco_warp.reset_data` resets for
        this model: no mocap, actuator activation or equality constraints), not `reset_data` itself, whose
        per-call kernel rebuild costs milliseconds of host time.
        """
        m1 = mask[:, None]
        self.qpos.copy_(torch.where(m1, self.qpos0, self.qpos))
        for buf in (self.qvel, self.qacc, self.qacc_warmstart, self.qfrc_applied, self.ctrl, self.sensordata):
            buf.masked_fill_(m1, 0.0)
        self.time.masked_fill_(mask, 0.0)

    def forward(self) -> None:
        """Recompute kinematics and contacts after writing qpos (used at start-up)."""
        with self._on_sim_stream():
            mjw.forward(self.model, self.data)

    # --- faults -------------------------------------------------------------------------------
    def overflow_report(self) -> str | None:
        """A message naming the buffer and config field to raise when any world overflowed (host sync)."""
        values, counts = torch.unique(self.overflow, return_counts=True)  # few distinct values: one small host read
        bits, worlds = 0, {}
        for value, count in zip(values.tolist(), counts.tolist()):
            bits |= int(value)
            for flag in OVERFLOW_FIXES:
                if int(value) & int(flag):
                    worlds[flag] = worlds.get(flag, 0) + count
        if bits == 0:
            return None
        self.overflow.zero_()
        n = self.overflow.shape[0]
        self.last_overflow_worlds = {flag.name: count / n for flag, count in worlds.items()}  # share since the last read
        names = []
        for flag, fix in OVERFLOW_FIXES.items():
            if bits & int(flag):
                names.append(f"{flag.name} in {worlds[flag]} of {n} worlds since the last check (fix: {fix}; now "
                             f"sim.nconmax={self.cfg.nconmax}, sim.njmax={self.cfg.njmax})")
        return "MuJoCo-Warp buffer overflow: " + "; ".join(names) if names else None

