"""The exported controller (TorchScript and ONNX) computes what the eager MbcController computes: from a random
init, from a stage-2 checkpoint (both agents, a_percep fed back over several steps, lit and dark height maps) and
from a stage-1 checkpoint (blind agent, a_percep exactly 0); the joint-target formula and the
metadata; the observation shapes the controller assumes match the real env's."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from configs.train import stage1_blind, train_cfg
from mbc_rl import export
from mbc_rl.controller import DEPLOY_INPUTS, load_controller, obs_shapes_for, random_controller
from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.roa_runner import RoaRunner
from tests.fake_env import FakeLeggedEnv

onnx = pytest.importorskip("onnx")
from onnx.reference import ReferenceEvaluator  # noqa: E402


def quietly(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """One-iteration stage-1 and stage-2 runs, on the fake env (the real obs shapes); the perceptive agent updates
    on iteration 0 (only the blind agent's first iteration is a history-encoder one)."""
    torch.manual_seed(0)
    cfg = stage1_blind()
    cfg.vae.mini_batch_size = 64
    s1 = tmp_path_factory.mktemp("s1") / "run"
    quietly(quietly(RoaRunner, FakeLeggedEnv(num_envs=8), cfg.to_rsl_rl_dict("s1"), log_dir=str(s1)).learn, 1)
    s2 = tmp_path_factory.mktemp("s2") / "run"
    runner = quietly(MultiAgentRunner, FakeLeggedEnv(num_envs=8, seed=1), train_cfg(stage=2).to_rsl_rl_dict("s2"),
                     log_dir=str(s2), stage1_checkpoint=s1 / "model_1.pt")
    quietly(runner.learn, 1)
    return s1 / "model_1.pt", s2 / "model_1.pt"


def inputs(batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    proprio, history, heightmap = (torch.randn(batch, d, generator=g) for d in (45, 450, 247))
    return proprio, history, heightmap, 0.3 * torch.randn(batch, 12, generator=g)


def run_onnx(session: ReferenceEvaluator, args: tuple[torch.Tensor, ...]) -> list[np.ndarray]:
    return session.run(None, {name: a.numpy() for name, a in zip(DEPLOY_INPUTS, args)})


def assert_files_match_eager(controller, out, batch: int = 5) -> None:
    files = export.export_all(controller, out)
    scripted = torch.jit.load(str(files["torchscript"]))
    session = ReferenceEvaluator(str(files["onnx"]))
    for seed in range(2):
        args = inputs(batch, seed)
        for heightmap in (args[2], torch.zeros_like(args[2])):  # perception on, then down
            case = (args[0], args[1], heightmap, args[3])
            with torch.no_grad():
                eager = controller.deploy(*case)
                ts = scripted(*case)
            for e, t, o in zip(eager, ts, run_onnx(session, case)):
                torch.testing.assert_close(t, e, rtol=0, atol=0)
                np.testing.assert_allclose(o, e.numpy(), rtol=1e-5, atol=1e-5)


def test_random_init_exports_match_eager_with_a_dynamic_batch(tmp_path):
    controller = random_controller(seed=3)
    assert_files_match_eager(controller, tmp_path, batch=5)  # exported with batch 2: the batch axis is dynamic
    proprio, history, heightmap, last = inputs(4)
    with torch.no_grad():
        targets, actions, a_percep = controller.deploy(proprio, history, heightmap, last)
    assert a_percep.abs().min() > 0  # the random init makes both agents act, so both paths are compared
    expected = torch.tensor(controller.deploy.default_joint_pos.tolist()) + 0.25 * actions.clamp(-10.0, 10.0)
    torch.testing.assert_close(targets, expected)
    meta = json.loads((tmp_path / "controller.json").read_text())
    assert list(meta["inputs"]) == list(DEPLOY_INPUTS)
    assert meta["inputs"]["heightmap"]["shape"] == ["N", 247] and meta["action_scale"] == 0.25
    assert meta["joint_order"][0] == "FL_hip_joint" and meta["policy_dt_s"] == pytest.approx(0.02)
    assert not list(tmp_path.glob("*.data"))  # ONNX weights inside the one file
    # version 2: what a robot-side runner (mbc_rl.sim2sim) needs beyond the network, checked by read_metadata
    assert export.read_metadata(tmp_path) == meta and meta["version"] == export.METADATA_VERSION == 2
    assert meta["sim"]["physics_dt_s"] == 0.005 and meta["sim"]["decimation"] == 4
    assert meta["action_delay"]["range_s"] == [0.0, 0.02] and meta["observation_clip"] == 100.0
    assert "clip(actions" in meta["outputs"]["actions"]["meaning"] and "kp * (q_target - q)" in meta["pd"]["law"]
    assert [t["name"] for t in meta["proprio_terms"]][1] == "projected_gravity"
    assert "unit vector" in meta["proprio_terms"][1]["source"] and "qpos[2]" in meta["heightmap"]["base_z"]
    assert meta["command"]["heading_controller"]["stiffness"] == 0.5
    assert meta["heightmap"]["nx"] * meta["heightmap"]["ny"] == 247


def test_stage2_checkpoint_exports_match_the_eager_controller_over_steps(checkpoints, tmp_path):
    _, stage2 = checkpoints
    controller = load_controller(stage2)
    assert "stage-2" in controller.source
    files = export.main(["--checkpoint", str(stage2), "--out", str(tmp_path)])
    assert_files_match_eager(controller, tmp_path / "again")
    scripted = torch.jit.load(str(files["torchscript"]))
    session = ReferenceEvaluator(str(files["onnx"]))
    # the eager controller keeps a_percep_{t-1}; the files get it fed back: three steps must agree
    controller.begin(3)
    last_ts = last_onnx = torch.zeros(3, 12)
    for t in range(3):
        proprio, history, heightmap, _ = inputs(3, seed=10 + t)
        if t == 2:
            heightmap = torch.zeros_like(heightmap)
        step = controller.act(TensorDict({"proprio": proprio, "proprio_history": history, "heightmap": heightmap},
                                         batch_size=[3]))
        targets, actions, last_ts = scripted(proprio, history, heightmap, last_ts)
        onnx_out = run_onnx(session, (proprio, history, heightmap, last_onnx))
        last_onnx = torch.from_numpy(onnx_out[2])
        torch.testing.assert_close(actions, step.actions, rtol=0, atol=0)
        torch.testing.assert_close(targets, step.joint_targets, rtol=0, atol=0)
        np.testing.assert_allclose(onnx_out[1], step.actions.numpy(), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(step.a_blind + step.a_percep, step.actions)
        assert step.a_percep.abs().max() > 0  # trained away from its zero-initialised head: both agents act


def test_stage1_checkpoint_is_the_blind_agent_with_a_zero_perceptive_action(checkpoints, tmp_path):
    stage1, _ = checkpoints
    controller = load_controller(stage1)
    assert "blind agent only" in controller.source
    proprio, history, heightmap, _ = inputs(4)
    step = controller.act(TensorDict({"proprio": proprio, "proprio_history": history, "heightmap": heightmap},
                                     batch_size=[4]))
    assert torch.equal(step.a_percep, torch.zeros(4, 12))
    with torch.no_grad():
        blind = controller.deploy.policy.blind(proprio, history, torch.zeros(4, 12))
    torch.testing.assert_close(step.actions, blind, rtol=0, atol=0)
    assert_files_match_eager(controller, tmp_path)


def test_a_checkpoint_of_another_kind_is_refused(tmp_path):
    torch.save({"format": "something-else"}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not an mbc checkpoint"):
        load_controller(tmp_path / "x.pt")


def test_the_assumed_observation_shapes_are_the_real_envs():
    import envs

    env = envs.make_env("go2_flat", num_envs=1, device="cpu")
    real = {k: tuple(v.shape[1:]) for k, v in env.get_observations().items()}
    assert obs_shapes_for("go2_flat") == real
    assert obs_shapes_for("go2_mbc") == real


def test_the_shipped_policy_loads_as_a_controller_and_exports(tmp_path):
    from mbc_rl.controller import shipped_policy

    path = shipped_policy()
    assert path is not None, "a policy is shipped under resources/policies/go2_mbc (manifest.json)"
    controller = load_controller(path)  # float16 weights, cast back by load_state_dict
    assert all(p.dtype == torch.float32 for p in controller.deploy.parameters())
    assert_files_match_eager(controller, tmp_path)
