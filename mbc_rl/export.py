"""Export the whole MBC controller (both agents, summed action, joint targets) as one deployable file.

    python -m mbc_rl.export --checkpoint logs/go2_mbc_stage2/<run>/model_<k>.pt --out out/export
    python -m mbc_rl.export --random-init --out out/export

Writes in --out:
- controller.pt    TorchScript, and controller.onnx (opset 18, dynamic batch): the same stateless network,
                   (proprio [N, 45], proprio_history [N, 450], heightmap [N, 247], last_a_percep [N, 12])
                   -> (joint_targets [N, 12], actions [N, 12], a_percep [N, 12]);
                   joint_targets = default_joint_pos + action_scale * clip(actions, -clip_actions, clip_actions),
                   the env's PD targets (rad); feed a_percep back as last_a_percep at the next step (zeros at start);
                   heightmap = zeros when perception is down;
- controller.json  (format mbc-controller, version 2) inputs, outputs, layouts, joint order, the target formula and
                   its constants, the PD law, physics step, decimation and delay, the observation clip and terms, the
                   heading-controller command, the height-map grid and noise, tau; `read_metadata` checks it.
The checkpoint play.py and the eval load by default is shipped by scripts/ship_policy.py, not by this module.
A comparison method's checkpoint (train.py --method) exports the same way: the same inputs and outputs except the
fed-back pair, last_state -> state (a GRU's hidden state [N, 256]; a feed-forward policy's one unused zero), and
no tau.
"""

from __future__ import annotations

import argparse
import json
import logging
import warnings
from pathlib import Path

import torch

from configs.env import JOINT_NAMES
from configs.overrides import apply_overrides
from mbc_rl.controller import Controller, DeployController, load_controller, random_controller

ONNX_OPSET = 18


def _cpu_module(controller: Controller) -> DeployController:
    import copy

    return copy.deepcopy(controller.deploy).to("cpu").eval()


def export_torchscript(controller: Controller, path: str | Path) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript; robots still run it
        torch.jit.script(_cpu_module(controller)).save(str(path))
    return Path(path)


def export_onnx(controller: Controller, path: str | Path) -> Path:
    module = _cpu_module(controller)
    # the exporter warns about torchvision ops and tree-spec internals that this network does not use
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (UserWarning, FutureWarning, DeprecationWarning))
        _onnx_export(module, path)
    return Path(path)


def _onnx_export(module: DeployController, path: str | Path) -> None:
    batch = torch.export.Dim("batch", min=1)
    torch.onnx.export(module, module.dummy_inputs(batch=2), str(path), input_names=module.input_names,
                      output_names=module.output_names, opset_version=ONNX_OPSET,
                      dynamic_shapes=tuple({0: batch} for _ in module.input_names), external_data=False,
                      verbose=False)  # weights inside the .onnx: one file to deploy


OUTPUT_MEANING = {
    "joint_targets": "PD targets q_target (rad), joint_order",
    "actions": "the summed action a_blind + a_percep, unclipped; the next proprio's last-action slot takes "
               "clip(actions, -clip_actions, clip_actions)",
    "a_percep": "the perceptive agent's action; feed back as last_a_percep at the next step",
    "state": "the policy's state (a GRU's hidden state; a feed-forward policy's one zero); feed back as last_state "
             "at the next step",
}
FEEDBACK_LAYOUT = {  # the fed-back input, by its name
    "last_a_percep": "the a_percep output of the previous step; zeros at an episode start",
    "last_state": "the state output of the previous step; zeros at an episode start",
}
JOINT_OUTPUTS = ("joint_targets", "actions", "a_percep")  # one value per joint
METADATA_FORMAT = "mbc-controller"
METADATA_VERSION = 2  # 2: physics step, delay, observation clip, PD law, command and base_z rules (issue #27)


def metadata(controller: Controller, task: str = "go2_mbc") -> dict:
    """Everything a robot-side runner (or mbc_rl.sim2sim) needs besides the network file and the MJCF."""
    import envs

    cfg = apply_overrides(envs.make_env_cfg(task), controller.env_overrides)  # a method's own history length
    d = controller.deploy
    dims = {k: list(controller.obs_shapes[k]) for k in ("proprio", "proprio_history", "heightmap")}
    feedback_in, feedback_out = d.input_names[-1], d.output_names[-1]
    dims[feedback_in] = [d.state_dim]
    widths = {name: dims[feedback_in][0] if name == feedback_out else len(JOINT_NAMES) for name in d.output_names}
    hm, noise, sc, ctl = cfg.heightmap, cfg.heightmap_noise, cfg.obs.scales, cfg.control
    nx, ny = (int(round((hi - lo) / hm.spacing)) + 1 for lo, hi in (hm.x_range, hm.y_range))
    clip = d.clip_actions
    return {
        "format": METADATA_FORMAT,
        "version": METADATA_VERSION,
        "source": controller.source,
        "inputs": {name: {"shape": ["N", *dims[name]]} for name in d.input_names},
        "outputs": {name: {"shape": ["N", widths[name]], "meaning": OUTPUT_MEANING[name]} for name in d.output_names},
        "layouts": {
            "proprio": "base angular velocity (base frame) x0.25 (3), projected gravity (3), command (v_x x2, v_y x2, "
                       "yaw rate x0.25) (3), joint position - default (12), joint velocity x0.05 (12), last action "
                       f"(12, clip(actions, -{clip}, {clip}) of the previous step)",
            "proprio_history": f"the last {cfg.obs.history_length} proprio frames, oldest first (newest = proprio)",
            "heightmap": f"clip(base_z - ground_z - {hm.nominal_height}, -{hm.clip}, {hm.clip}) m on a yaw-aligned "
                         f"grid x {list(hm.x_range)} (forward, slow axis) by y {list(hm.y_range)}, spacing "
                         f"{hm.spacing} m, row-major; all zeros when perception is down",
            feedback_in: FEEDBACK_LAYOUT[feedback_in],
        },
        # each proprio term in order: what it is, the scale it is multiplied by, and where it comes from
        "proprio_terms": [
            {"name": "base_ang_vel", "size": 3, "scale": sc.ang_vel,
             "source": "free-joint angular velocity qvel[3:6], already in the base frame (rad/s)"},
            {"name": "projected_gravity", "size": 3, "scale": 1.0,
             "source": "the unit vector (0, 0, -1) (world) rotated into the base frame: R(q)^T (0, 0, -1), not m/s^2"},
            {"name": "command", "size": 3, "scale": [sc.command_lin, sc.command_lin, sc.command_yaw],
             "source": "(v_x m/s, v_y m/s, yaw rate rad/s); the yaw rate is the heading controller's output (see "
                       "'command'), not a free input"},
            {"name": "joint_pos", "size": 12, "scale": sc.joint_pos, "source": "q - default_joint_pos (rad)"},
            {"name": "joint_vel", "size": 12, "scale": sc.joint_vel, "source": "qdot (rad/s)"},
            {"name": "last_action", "size": 12, "scale": 1.0,
             "source": f"clip(actions, -{clip}, {clip}) of the previous step (the env stores the clipped action); "
                       "zeros at an episode start"},
        ],
        "observation_clip": cfg.obs.clip,  # proprio is clipped to +-this before it enters proprio and the history
        "history": {"length": cfg.obs.history_length, "order": "oldest first, newest = this step's proprio",
                    "at_episode_start": "every slot filled with the first proprio frame"},
        "command": {
            "heading_controller": {"yaw_rate": "clip(stiffness * wrap_to_pi(heading - yaw), -limit, limit)",
                                   "stiffness": cfg.commands.heading_stiffness, "limit": 1.0,
                                   "yaw": "atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)) of the base quaternion (w, x, y, z)"},
            "trained_ranges": {"lin_vel_x": list(cfg.commands.lin_vel_x), "lin_vel_y": list(cfg.commands.lin_vel_y),
                               "heading": list(cfg.commands.heading)},
            "evaluated": {"lin_vel_x": 1.0, "lin_vel_y": 0.0, "heading": 0.0},
        },
        "heightmap": {
            "x_range": list(hm.x_range), "y_range": list(hm.y_range), "spacing": hm.spacing, "nx": nx, "ny": ny,
            "order": "row-major, x (forward) the slow axis: point k = (x_range[0] + spacing (k // ny), "
                     "y_range[0] + spacing (k % ny)) in the yaw frame",
            "frame": "centred on the base xy, rotated by the base yaw only (roll and pitch ignored)",
            "base_z": "world z of the base body frame origin (free-joint qpos[2]), not the CoM, not above ground",
            "ground_z": "world z of the top terrain surface straight below the point (a vertical ray down)",
            "nominal_height": hm.nominal_height, "clip": hm.clip, "scale": hm.scale,
            "update_period_s": noise.update_period_s,
            "noise": {"hold": noise.hold, "stagger": noise.stagger, "base_z_range": list(noise.base_z_range),
                      "gaussian_std": noise.gaussian_std, "gaussian_clip": noise.gaussian_clip,
                      "spike_fraction": noise.spike_fraction, "spike_magnitude": list(noise.spike_magnitude),
                      "rule": "per refresh: base_z += U(base_z_range) per robot; ground_z += clip(N(0, std), +-clip) "
                              "and, with probability spike_fraction, +-U(spike_magnitude) per point; before the clip. "
                              "hold: refreshed every update_period_s, held in between (stagger: random phase)"},
        },
        "joint_order": JOINT_NAMES,
        "joint_targets": "default_joint_pos + action_scale * clip(actions, -clip_actions, clip_actions) (rad, PD)",
        "default_joint_pos": d.default_joint_pos.tolist(),
        "action_scale": d.action_scale,
        "clip_actions": clip,
        "pd": {"kp": ctl.kp, "kd": ctl.kd, "torque_limits": list(ctl.torque_limits),
               "law": "tau = clip(kp * (q_target - q) - kd * qdot, -torque_limit, torque_limit), recomputed before "
                      "every physics step from that step's q and qdot; tau goes to the joint's motor directly",
               "rate_hz": 1.0 / cfg.sim.dt},
        "sim": {"physics_dt_s": cfg.sim.dt, "decimation": cfg.sim.decimation, "solver_iterations":
                cfg.sim.solver_iterations, "ls_iterations": cfg.sim.ls_iterations, "cone": cfg.sim.cone},
        "action_delay": {"range_s": [0.0, cfg.randomization.max_delay_s], "unit_s": cfg.sim.dt,
                         "rule": "d physics steps, d an integer uniform in 0 .. range_s[1] / unit_s, drawn per robot "
                                 "at reset: the first d physics steps of a policy step still track the previous "
                                 "step's targets"},
        "policy_dt_s": cfg.sim.dt * cfg.sim.decimation,
        "heightmap_update_period_s": noise.update_period_s,
        "vae_tau": controller.tau,
        "vae_edge_tau": getattr(getattr(controller, "gate", None), "edge_tau", None),  # None: E alone (or no VAE)
        "onnx_opset": ONNX_OPSET,
    }


class ControllerJsonError(ValueError):
    """controller.json is missing, of another version, or does not fit the network or the robot."""


REQUIRED_FIELDS = ("format", "version", "inputs", "outputs", "joint_order", "default_joint_pos", "action_scale",
                   "clip_actions", "pd", "sim", "action_delay", "observation_clip", "proprio_terms", "history",
                   "command", "heightmap")


def read_metadata(path: str | Path) -> dict:
    """controller.json (a file or its directory), checked: version, required fields and their sizes."""
    path = Path(path)
    path = path / "controller.json" if path.is_dir() else path
    if not path.is_file():
        raise ControllerJsonError(f"{path}: no such file (fix: python -m mbc_rl.export --checkpoint PATH --out "
                                  f"{path.parent})")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ControllerJsonError(f"{path}: not JSON ({error})") from None
    return validate_metadata(meta, str(path))


def validate_metadata(meta: dict, where: str = "controller.json") -> dict:
    """Raise ControllerJsonError naming the field that is missing or wrong; return meta unchanged."""
    def bad(field: str, problem: str) -> ControllerJsonError:
        return ControllerJsonError(f"{where}: field '{field}' {problem} (fix: re-export with python -m mbc_rl.export "
                                   f"--checkpoint PATH --out DIR, which writes version {METADATA_VERSION})")

    if meta.get("format") != METADATA_FORMAT:
        raise bad("format", f"is {meta.get('format')!r}, expected {METADATA_FORMAT!r}")
    if meta.get("version") != METADATA_VERSION:
        raise bad("version", f"is {meta.get('version')!r}; this code reads version {METADATA_VERSION} only")
    for field in REQUIRED_FIELDS:
        if field not in meta:
            raise bad(field, "is missing")
    joints = len(meta["joint_order"])
    sizes = {"default_joint_pos": len(meta["default_joint_pos"]), "pd.torque_limits": len(meta["pd"]["torque_limits"]),
             **{f"outputs.{k}": v["shape"][-1] for k, v in meta["outputs"].items() if k in JOINT_OUTPUTS}}
    for field, size in sizes.items():
        if size != joints:
            raise bad(field, f"has {size} entries but joint_order has {joints}")
    proprio = meta["inputs"]["proprio"]["shape"][-1]
    terms = sum(t["size"] for t in meta["proprio_terms"])
    if terms != proprio:
        raise bad("proprio_terms", f"add up to {terms} values but inputs.proprio is {proprio}")
    history = meta["inputs"]["proprio_history"]["shape"][-1]
    if history != proprio * meta["history"]["length"]:
        raise bad("history.length", f"is {meta['history']['length']} but inputs.proprio_history is {history} = "
                                    f"{history / proprio:g} x {proprio}")
    hm = meta["heightmap"]
    if hm["nx"] * hm["ny"] != meta["inputs"]["heightmap"]["shape"][-1]:
        raise bad("heightmap.nx", f"x ny = {hm['nx']} x {hm['ny']} but inputs.heightmap is "
                                  f"{meta['inputs']['heightmap']['shape'][-1]}")
    return meta


def export_all(controller: Controller, out: str | Path, task: str = "go2_mbc") -> dict[str, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"torchscript": export_torchscript(controller, out / "controller.pt"),
             "onnx": export_onnx(controller, out / "controller.onnx")}
    files["metadata"] = out / "controller.json"
    files["metadata"].write_text(json.dumps(metadata(controller, task), indent=2))
    return files


def main(argv: list[str] | None = None) -> dict[str, Path]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="a stage-2 (or stage-1) model_<k>.pt")
    source.add_argument("--random-init", action="store_true", help="an untrained controller")
    p.add_argument("--out", required=True)
    p.add_argument("--task", default="go2_mbc")
    args = p.parse_args(argv)
    controller = random_controller(task=args.task) if args.random_init else load_controller(args.checkpoint, "cpu",
                                                                                              args.task)
    files = export_all(controller, args.out, args.task)
    for kind, path in files.items():
        print(f"[export] {kind}: {path}")
    return files


if __name__ == "__main__":
    main()
