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
- controller.json  inputs, outputs, layouts, joint order, the target formula and its constants, rates, tau.
The checkpoint play.py and the eval load by default is shipped by scripts/ship_policy.py, not by this module.
"""

from __future__ import annotations

import argparse
import json
import logging
import warnings
from pathlib import Path

import torch

from configs.env import JOINT_NAMES
from mbc_rl.controller import DEPLOY_INPUTS, DEPLOY_OUTPUTS, DeployController, MbcController, load_controller, \
    random_controller

ONNX_OPSET = 18


def _cpu_module(controller: MbcController) -> DeployController:
    import copy

    return copy.deepcopy(controller.deploy).to("cpu").eval()


def export_torchscript(controller: MbcController, path: str | Path) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.13 deprecates TorchScript; robots still run it
        torch.jit.script(_cpu_module(controller)).save(str(path))
    return Path(path)


def export_onnx(controller: MbcController, path: str | Path) -> Path:
    module = _cpu_module(controller)
    # the exporter warns about torchvision ops and tree-spec internals that this network does not use
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", (UserWarning, FutureWarning, DeprecationWarning))
        _onnx_export(module, path)
    return Path(path)


def _onnx_export(module: DeployController, path: str | Path) -> None:
    batch = torch.export.Dim("batch", min=1)
    torch.onnx.export(module, module.dummy_inputs(batch=2), str(path), input_names=list(DEPLOY_INPUTS),
                      output_names=list(DEPLOY_OUTPUTS), opset_version=ONNX_OPSET,
                      dynamic_shapes={name: {0: batch} for name in DEPLOY_INPUTS}, external_data=False,
                      verbose=False)  # weights inside the .onnx: one file to deploy


def metadata(controller: MbcController, task: str = "go2_mbc") -> dict:
    """Everything a robot-side runner needs besides the network file."""
    import envs

    cfg = envs.make_env_cfg(task)
    d = controller.deploy
    dims = {k: list(controller.obs_shapes[k]) for k in ("proprio", "proprio_history", "heightmap")}
    dims["last_a_percep"] = [d.policy.blind.percep_action_dim]
    hm = cfg.heightmap
    return {
        "source": controller.source,
        "inputs": {name: {"shape": ["N", *dims[name]]} for name in DEPLOY_INPUTS},
        "outputs": {name: {"shape": ["N", len(JOINT_NAMES)]} for name in DEPLOY_OUTPUTS},
        "layouts": {
            "proprio": "base angular velocity (base frame) x0.25 (3), projected gravity (3), command (v_x x2, v_y x2, "
                       "yaw rate x0.25) (3), joint position - default (12), joint velocity x0.05 (12), last action "
                       "(12, the summed action a_t-1)",
            "proprio_history": f"the last {cfg.obs.history_length} proprio frames, oldest first (newest = proprio)",
            "heightmap": f"clip(base_z - ground_z - {hm.nominal_height}, -{hm.clip}, {hm.clip}) m on a yaw-aligned "
                         f"grid x {list(hm.x_range)} (forward, slow axis) by y {list(hm.y_range)}, spacing "
                         f"{hm.spacing} m, row-major; all zeros when perception is down",
            "last_a_percep": "the a_percep output of the previous step; zeros at an episode start",
        },
        "joint_order": JOINT_NAMES,
        "joint_targets": "default_joint_pos + action_scale * clip(actions, -clip_actions, clip_actions) (rad, PD)",
        "default_joint_pos": d.default_joint_pos.tolist(),
        "action_scale": d.action_scale,
        "clip_actions": d.clip_actions,
        "pd": {"kp": cfg.control.kp, "kd": cfg.control.kd, "torque_limits": list(cfg.control.torque_limits)},
        "policy_dt_s": cfg.sim.dt * cfg.sim.decimation,
        "heightmap_update_period_s": cfg.heightmap_noise.update_period_s,
        "vae_tau": controller.tau,
        "onnx_opset": ONNX_OPSET,
    }


def export_all(controller: MbcController, out: str | Path, task: str = "go2_mbc") -> dict[str, Path]:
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
