"""play.py: the height map is non-zero before the drop and exactly zero from the drop step on (a fault reset
cannot bring it back); the gait numbers it records and reports; time arguments; the no-policy message; --viewer
without a display; and the headless CLI on the CPU with a freshly initialised controller writes its PNG, JSON and
(where GL works) MP4, or says why not."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from configs import terrain as layouts
from mbc_rl import controller as controller_module
from mbc_rl.controller import random_controller
from mbc_rl.rollout import Trajectory, make_protocol_env, play_terrain, rollout
from tests.fake_env import ConstantActions

REPO = Path(__file__).resolve().parents[1]
# a 2 x 2 grid of the eval stairs (8 m tiles): a small hfield, quick to build and to render
TINY = {"terrain.num_rows": 2, "terrain.num_cols": 2, "terrain.border_size": 2.0}
TINY_ARGS = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]


def import_play():
    sys.path.insert(0, str(REPO))
    import play

    return play


@pytest.mark.parametrize("drop", [0, 7])
def test_the_height_map_is_exactly_zero_from_the_drop_step_on(drop, one_thread):
    steps = 14
    env = make_protocol_env("go2_mbc", 3, "cpu", play_terrain("stairs"), steps, drop_step=drop, overrides=TINY)
    resets = []

    def fault_reset(t, env):  # a simulator-fault reset of robot 0 right after the drop must not relight its map
        if t == drop + 2:
            env.reset_idx(torch.tensor([0]))
            resets.append(t)

    traj = rollout(env, random_controller(), steps, drop_step=drop, on_step=fault_reset)
    assert resets == [drop + 2]
    if drop > 0:
        assert (traj.heightmap_absmax[:drop] > 0).all()  # stairs (and noise) under every robot before the drop
        assert traj.perception[:drop].all()
    assert (traj.heightmap_absmax[drop:] == 0).all()
    assert not traj.perception[drop:].any()
    assert (traj.a_percep_norm > 0).all()  # the perceptive agent acts on what it sees


def test_the_ablation_switches_the_perceptive_agent_off_at_the_drop(one_thread):
    steps, drop = 10, 4
    env = make_protocol_env("go2_mbc", 3, "cpu", play_terrain("stairs"), steps, drop_step=drop, overrides=TINY)
    controller = random_controller()
    traj = rollout(env, controller, steps, drop_step=drop, percep_off_at_drop=True)
    assert (traj.a_percep_norm[:drop] > 0).all()  # both agents act while the map is on
    assert (traj.a_percep_norm[drop:] == 0).all() and (traj.a_blind_norm[drop:] > 0).all()
    assert (controller.last_a_percep == 0).all()  # the blind agent is fed a_percep = 0 too
    controller.begin(3)
    assert controller.percep_scale == 1.0  # a new rollout starts with both agents on


def test_percep_scale_scales_what_the_robot_applies_and_the_blind_agent_sees(one_thread):
    env = make_protocol_env("go2_mbc", 3, "cpu", play_terrain("stairs"), 4, overrides=TINY)
    obs, controller = env.get_observations(), random_controller()
    controller.begin(3)
    trained = controller.act(obs)
    controller.begin(3)
    controller.percep_scale = 2.0
    probe = controller.act(obs)
    assert torch.equal(probe.a_blind, trained.a_blind)  # same fed-back state, same blind action
    assert torch.allclose(probe.a_percep, 2.0 * trained.a_percep) and (trained.a_percep.abs() > 0).any()
    assert torch.allclose(probe.actions, probe.a_blind + probe.a_percep)
    assert torch.equal(controller.last_a_percep, probe.a_percep)  # the blind agent is fed the scaled action
    assert not torch.allclose(probe.joint_targets, trained.joint_targets)


def test_the_ablation_needs_a_drop_time():
    play = import_play()
    with pytest.raises(SystemExit):
        play.parse_args(["--percep-off-after-drop"])


def test_the_stair_rise_sets_the_riser_of_the_stairs_only(capsys):
    play = import_play()
    assert play.parse_args([]).field.step_height == (0.13, 0.13)  # the protocol's stairs
    assert play.parse_args(["--stair-rise", "0.08", "--terrain", "stairs_down"]).field.step_height == (0.08, 0.08)
    for bad, why in ((["--terrain", "flat", "--stair-rise", "0.1"], "--terrain stairs"),
                     (["--stair-rise", "0.5"], "outside")):
        with pytest.raises(SystemExit):
            play.parse_args(bad)
        assert why in capsys.readouterr().err


def test_the_map_stays_on_without_a_drop(one_thread):
    env = make_protocol_env("go2_mbc", 2, "cpu", play_terrain("stairs"), 6, overrides=TINY)
    traj = rollout(env, random_controller(), 6)
    assert (traj.heightmap_absmax > 0).all() and traj.perception.all()


def scripted_trajectory(steps: int = 500, n: int = 4) -> Trajectory:
    dt = 0.02
    x = (torch.arange(steps + 1, dtype=torch.float32) * dt).view(-1, 1).repeat(1, n)
    zeros, false = torch.zeros(steps + 1, n), torch.zeros(steps + 1, n, dtype=torch.bool)
    decision = torch.zeros(steps, n)
    return Trajectory(dt=dt, x=x, y=zeros.clone(), z=zeros.clone(), roll=zeros.clone(), pitch=zeros.clone(),
                      forward_speed=zeros + 1.0, command_x=zeros + 1.0, collision=false.clone(), reset=false.clone(),
                      heightmap_absmax=zeros + 0.5, perception=~false, a_blind_norm=decision, a_percep_norm=decision,
                      recon_error=decision, familiar=decision.bool(), origin=torch.zeros(n, 3))


def test_the_rollout_records_which_feet_are_down_and_whether_a_motor_is_at_its_limit(one_thread):
    env = make_protocol_env("go2_mbc", 2, "cpu", layouts.flat(), 40)
    actions = torch.zeros(2, 12)
    actions[1] = 10.0  # 2.5 rad past the default pose: Kp 40 asks for 100 N m, beyond every motor's limit
    traj = rollout(env, ConstantActions(actions), 40)
    assert not traj.feet_contact[0].any()  # spawned in the air
    assert traj.feet_contact[-1, 0].all()  # robot 0 holds the default pose: standing on all four feet
    assert traj.torque_saturated[-1].tolist() == [False, True]
    assert traj.torque_saturated[2:, 1].all()  # from the step after the first (an action delay may span one)
    assert not traj.torque_saturated[0].any()  # no torque before the first step


def test_the_summary_counts_falls_around_the_drop_and_who_kept_walking():
    play = import_play()
    traj = scripted_trajectory()
    drop = 250
    traj.heightmap_absmax[drop:] = 0.0
    traj.roll[100:, 1] = 1.5  # robot 1 falls before the drop
    traj.x[301:, 2] = traj.x[300, 2] + 0.005  # robot 2 stops 1 s after the drop: stuck at step 396
    traj.pitch[450:, 3] = -1.4  # robot 3 falls after the drop
    out = play.summary(traj, drop)
    assert (out["falls_before_drop"], out["falls_after_drop"], out["falls_total"]) == (1, 1, 2)
    assert out["alive_at_drop"] == 3 and out["walking_forward_after_drop"] == pytest.approx(1 / 3)
    assert out["walking_forward_before_drop"] == pytest.approx(3 / 4)  # robots 2 and 3 walked until the drop
    # up to the first fall (x of the sample before it); a stuck robot keeps the x where it stopped
    assert out["mean_x_displacement_m"] == pytest.approx((10.0 + 1.98 + 6.005 + 8.98) / 4, abs=1e-4)
    assert out["heightmap_max_abs_before_drop"] == 0.5 and out["heightmap_max_abs_after_drop"] == 0.0
    assert play.summary(traj, None)["falls_total"] == 2 and "falls_after_drop" not in play.summary(traj, None)


def test_the_summary_reports_how_high_the_feet_swing_until_a_fall():
    play = import_play()
    traj = scripted_trajectory(steps=200, n=2)
    clearance = torch.zeros(201, 2, 4)
    clearance[10] = 0.5  # the spawn's settling (before 1 s): not a step
    clearance[100, :, :2], clearance[120, :, 2:] = 0.04, 0.06  # a trot: two feet at a time
    clearance[150, 1] = 0.3  # robot 1's flight after its fall at step 140: not a step either
    traj.foot_clearance, traj.roll[140:, 1] = clearance, 1.5
    assert play.summary(traj, None)["foot_lift_m"] == pytest.approx(0.05)
    traj.foot_clearance = None  # a trajectory without feet (older recordings) has no such key
    assert "foot_lift_m" not in play.summary(traj, None)


def test_the_summary_reports_how_often_all_four_feet_are_down_and_a_motor_is_at_its_limit():
    play = import_play()
    traj = scripted_trajectory(steps=200, n=2)
    contact = torch.zeros(201, 2, 4, dtype=torch.bool)
    contact[:, :, :2] = True  # a trot: two feet down ...
    contact[:50] = True  # ... after a settling second on all four (not counted)
    contact[101:, 1] = True  # robot 1 stops with all four feet down from step 101 (2.02 s) on
    saturated = torch.zeros(201, 2, dtype=torch.bool)
    saturated[50:60, 0] = True
    saturated[150:, 1] = True  # after robot 1's fall at step 140: not counted
    traj.feet_contact, traj.torque_saturated, traj.roll[140:, 1] = contact, saturated, 1.5
    out = play.summary(traj, None)
    assert out["four_feet_down_share"] == pytest.approx((0 / 151 + 39 / 90) / 2)
    assert out["torque_saturated_share"] == pytest.approx((10 / 151 + 0 / 90) / 2)
    traj.feet_contact = traj.torque_saturated = None
    assert not {"four_feet_down_share", "torque_saturated_share"} & set(play.summary(traj, None))


def test_time_arguments():
    play = import_play()
    assert play.parse_time("5s") == 250 and play.parse_time("250") == 250 and play.parse_time("2.5s") == 125
    assert play.parse_time("0s") == 0
    with pytest.raises(argparse.ArgumentTypeError):
        play.parse_time("five")
    with pytest.raises(SystemExit):
        play.parse_args(["--drop-heightmap-at", "30s", "--duration", "20s"])


def test_the_shipped_policy_is_the_manifests_stage2_file_else_its_stage1_file(tmp_path):
    assert controller_module.shipped_policy(tmp_path) is None
    (tmp_path / "stage1.pt").write_bytes(b"1")
    (tmp_path / "manifest.json").write_text(json.dumps({"stage1": {"file": "stage1.pt"}}))
    assert controller_module.shipped_policy(tmp_path) == tmp_path / "stage1.pt"
    (tmp_path / "stage2.pt").write_bytes(b"2")
    (tmp_path / "manifest.json").write_text(json.dumps({"stage1": {"file": "stage1.pt"},
                                                        "stage2": {"file": "stage2.pt"}}))
    assert controller_module.shipped_policy(tmp_path) == tmp_path / "stage2.pt"


def test_without_a_policy_the_message_says_how_to_train_one(tmp_path, monkeypatch):
    monkeypatch.setattr(controller_module, "SHIPPED_DIR", tmp_path / "none")
    with pytest.raises(FileNotFoundError) as error:
        controller_module.find_checkpoint(None, None, str(tmp_path))
    text = str(error.value)
    assert "python train.py --task go2_mbc --stage 1" in text and "--stage 2" in text and "--random-init" in text
    with pytest.raises(FileNotFoundError, match="--run nope"):
        controller_module.find_checkpoint(None, "nope", str(tmp_path))


def test_the_viewer_needs_a_display(monkeypatch):
    from mbc_rl.render import LiveViewer

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="needs a display"):
        LiveViewer(None, 0, 0.02)


def run_play(out: Path, extra_env: dict | None = None) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "play.py", "--random-init", "--num-envs", "2", "--duration", "1s",
           "--drop-heightmap-at", "0.5s", "--terrain", "stairs", "--video-fps", "10", "--out", str(out), *TINY_ARGS]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(extra_env or {})})


def check_png_and_json(out: Path) -> dict:
    png = out / "play.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    summary = json.loads((out / "play.json").read_text())
    assert summary["robots"] == 2 and summary["steps"] == 50 and summary["drop_step"] == 25
    assert summary["heightmap_max_abs_before_drop"] > 0 and summary["heightmap_max_abs_after_drop"] == 0
    for key in ("falls_before_drop", "falls_after_drop", "mean_x_displacement_m", "walking_forward_after_drop"):
        assert key in summary
    assert summary["falls_before_drop"] + summary["falls_after_drop"] == summary["falls_total"]
    return summary


def test_play_cli_headless_random_init(tmp_path):
    result = run_play(tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = check_png_and_json(tmp_path)
    mp4 = tmp_path / "play.mp4"
    if summary["video"].startswith("wrote"):
        imageio = pytest.importorskip("imageio.v2")
        frames = imageio.mimread(mp4)
        assert len(frames) == 11 and frames[0].shape == (240, 320, 3)  # 1 s at 10 fps, both ends included
        assert frames[0].std() > 5  # a picture, not a blank buffer
    else:  # no GL or no imageio here: the run says so and still wrote the rest
        assert summary["video"].startswith("no MP4:") and ("OpenGL" in summary["video"] or "imageio" in
                                                          summary["video"])
        assert "no MP4" in result.stdout and not mp4.exists()


def test_play_cli_without_gl_says_so_and_writes_the_rest(tmp_path):
    result = run_play(tmp_path, {"MUJOCO_GL": "disable"})
    assert result.returncode == 0, result.stderr[-3000:]
    summary = check_png_and_json(tmp_path)
    assert summary["video"].startswith("no MP4: no OpenGL context") and "libosmesa6" in summary["video"]
    assert "[play] no MP4: no OpenGL context" in result.stdout
    assert not (tmp_path / "play.mp4").exists()


@pytest.mark.parametrize("libs, backend", [({"OSMesa", "EGL"}, "osmesa"), ({"EGL"}, "egl"), (set(), "disable")])
def test_headless_gl_backend_is_one_whose_library_exists(monkeypatch, libs, backend):
    # MUJOCO_GL=egl on a machine without libEGL made `import mujoco` itself fail (the GPU machine, session 8)
    import ctypes.util

    from mbc_rl import render

    for var in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: f"lib{name}.so" if name in libs else None)
    assert render.choose_gl_backend() == backend
    assert os.environ["MUJOCO_GL"] == backend
    assert os.environ.get("PYOPENGL_PLATFORM") == (None if backend == "disable" else backend)
