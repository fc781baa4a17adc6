"""mbc_rl.sim2sim: the C MuJoCo observation builder and PD equal the MuJoCo-Warp env's for the same robot state
(proprio, history, height map on the env's own hfield, torques), the shipped controller walks on flat ground at
1 m/s in C MuJoCo, the courses do what their names say, and a bad controller.json is a clear error."""

from __future__ import annotations

import copy
import json
import shutil

import mujoco
import numpy as np
import pytest
import torch
import warp as wp

from configs import terrain as layouts
from mbc_rl import export
from mbc_rl.rollout import play_terrain, protocol_env_cfg
from mbc_rl.sim2sim import courses, worker
from mbc_rl.sim2sim.contract import ContractError, check_model, from_metadata
from mbc_rl.sim2sim.heightmap import HeightMapSensor, RayCaster
from mbc_rl.sim2sim.observe import History, RobotState, heading_yaw_rate, proprio
from mbc_rl.sim2sim.pd import delayed_target, pd_torque
from mbc_rl.sim2sim.policy import load_policy
from mbc_rl.sim2sim.scene import configure, hide_robots_from_rays, robot_index

XML = "resources/robots/go2/go2.xml"
SMALL = {"terrain.tile_size": 4.0, "terrain.border_size": 2.0, "terrain.num_rows": 2, "terrain.num_cols": 2}


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped stage-2 controller, exported once (controller.pt, .onnx, .json)."""
    out = tmp_path_factory.mktemp("controller")
    controller = export.load_controller("resources/policies/go2_mbc/stage2.pt")
    export.export_all(controller, out)
    return out


@pytest.fixture(scope="module")
def meta(shipped):
    return export.read_metadata(shipped)


def test_observations_and_pd_equal_the_mujoco_warp_envs_for_the_same_state(meta):
    """Same robot state -> same proprio, history, height map (noise off) and PD torques, over a few steps on the
    env's pyramid stairs, robots turned off the heading so the heading controller and the yaw frame matter."""
    import envs
    from envs.sim import pd_torque_kernel

    cfg = protocol_env_cfg("go2_mbc", layouts.stairs(0.31, 0.13, "up", num_rows=2, num_cols=2), steps=10, overrides={
        **SMALL, "obs.noise.enabled": False, "heightmap_noise.enabled": False, "init_state.yaw_range": (0.5, 0.5)})
    env = envs.make_env("go2_mbc", num_envs=3, device="cpu", cfg=cfg)
    c = from_metadata(meta)
    model = copy.deepcopy(env.mj_model)
    configure(model, c)
    hide_robots_from_rays(model)
    data = mujoco.MjData(model)
    idx = robot_index(model, c, [""])
    sensor = HeightMapSensor(c, RayCaster(c, model), 1, np.random.default_rng(0), noise=False)
    g = torch.Generator().manual_seed(0)
    obs, actions = env.get_observations(), torch.zeros(3, 12)
    histories = [History(c, 1) for _ in range(3)]
    for t in range(4):
        for i in range(3):
            data.qpos[:], data.qvel[:] = env.sim.qpos[i].double().numpy(), env.sim.qvel[i].double().numpy()
            mujoco.mj_forward(model, data)
            s = RobotState(data.qpos, data.qvel, idx)
            command = env.commands[i].double().numpy()[None].copy()  # step 0: the env's reset draw (see report)
            if t > 0:  # from the first step on the yaw rate is the heading controller's output
                ours = heading_yaw_rate(c, 0.0, s.yaw)
                np.testing.assert_allclose(ours, command[:, 2], atol=1e-5)
                command[:, 2] = ours
            last = np.clip(actions[i].double().numpy()[None], -c.clip_actions, c.clip_actions)
            frame = proprio(c, s, command, last)
            np.testing.assert_allclose(frame[0], obs["proprio"][i].numpy(), atol=2e-5, rtol=0)
            hist = histories[i].push(frame, np.array([t == 0]))
            np.testing.assert_allclose(hist[0], obs["proprio_history"][i].numpy(), atol=2e-5, rtol=0)
            hm = sensor.update(data, s.pos, s.yaw)
            np.testing.assert_allclose(hm[0], obs["heightmap"][i].numpy(), atol=1e-4, rtol=0)
        if t == 0:
            assert (obs["heightmap"].abs() > 0.05).any(), "the maps must see the stairs"
        actions = 2.0 * torch.randn(3, 12, generator=g)
        actions[0, 0] = 15.0  # the last-action slot takes the clipped value
        obs, *_ = env.step(actions)
    # the PD: the env's own kernel on its own arrays vs pd.py, at a delayed and an undelayed sub-step
    sim = env.sim
    sim.delay_steps.copy_(torch.tensor([2, 0, 4], dtype=torch.int32))
    for sub in (0, 3):
        wp.launch(pd_torque_kernel, dim=(3, 12), device="cpu",
                  inputs=[sim.data.qpos, sim.data.qvel, sim._target_prev, sim._target_new, sim._delay, sub, sim._kp,
                          sim._kd, sim._strength, sim._limits], outputs=[sim.data.ctrl, sim._torque])
        target = delayed_target(sim.target_prev.double().numpy(), sim.target_new.double().numpy(),
                                sim.delay_steps.numpy(), sub)
        ours = pd_torque(sim.qpos[:, 7:].double().numpy(), sim.qvel[:, 6:].double().numpy(), target,
                         sim.kp.double().numpy(), sim.kd.double().numpy(), c.torque_limits,
                         sim.motor_strength.double().numpy())
        np.testing.assert_allclose(ours, sim.torques.double().numpy(), atol=1e-4, rtol=1e-5)
    assert (np.abs(ours) >= c.torque_limits - 1e-6).any()  # some torque clipped: the limits are compared too
    assert (c.kp, c.kd) == (env.cfg.control.kp, env.cfg.control.kd)
    np.testing.assert_allclose(c.torque_limits, env.cfg.control.torque_limits)


def test_the_shipped_controller_walks_on_flat_ground_in_c_mujoco(shipped, meta):
    co = courses.build("flat", play_terrain("flat"), 2)
    job = worker.Job(meta, str(shipped), "onnx", XML, co, [0, 1], 150, None, False, None, (1.0, 0.0, 0.0), 0)
    rec = worker.run(job)
    walked = rec["x"][-1] - rec["x"][0]
    assert (walked > 2.2).all(), walked  # 3 s at 1 m/s, from a standing start
    assert rec["forward_speed"][50:].mean() > 0.8
    assert np.abs(rec["roll"]).max() < 0.5 and np.abs(rec["pitch"]).max() < 0.5 and not rec["reset"].any()
    # TorchScript runs the same network
    args = [np.random.default_rng(0).normal(size=(2, d)).astype(np.float32) for d in (45, 450, 247, 12)]
    for a, b in zip(load_policy(shipped, "onnx")(*args), load_policy(shipped, "torchscript")(*args)):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_courses_do_what_their_names_say():
    for name in ("stairs", "stairs_down"):
        co = courses.build(name, play_terrain(name), 2)
        steps = co.boxes[1:-1]
        tops = steps[:, 4]
        rises = np.diff(np.concatenate([[co.spawn_z], tops]))
        assert np.allclose(rises, 0.13 if name == "stairs" else -0.13)  # only climbs / only descends
        assert np.allclose(steps[:, 1] - steps[:, 0], 0.31) and steps[-1, 1] >= 21.0 and steps[0, 0] == 1.0
    gap = courses.build("gap", play_terrain("gap"), 2)
    assert gap.params["holes"][0] == [1.0, 1.45]
    pit = courses.build("pit", play_terrain("pit"), 2)
    assert np.isclose(pit.boxes[:, 4].min(), -0.40)
    disc = courses.build("discrete", play_terrain("discrete"), 3)
    assert np.abs(disc.boxes[:, 4]).max() <= 0.15 + 1e-9
    pil = courses.build("pillars", play_terrain("pillars"), 2)
    assert np.allclose(pil.boxes[1:, 1] - pil.boxes[1:, 0], 0.5) and (pil.boxes[1:, 0] >= 1.0).all()
    with pytest.raises(ValueError, match="unknown course"):
        courses.build("stairs_sideways", play_terrain("stairs"), 2)


def test_heightmap_rays_read_vertical_risers_and_skip_the_robots(meta):
    """On the box stairs the map reads base_z - step top - 0.3 at every point, robots (under the map) unseen."""
    c = from_metadata(meta)
    co = courses.build("stairs", play_terrain("stairs"), 2)
    job = worker.Job(meta, "", "onnx", XML, co, [0, 1], 1, None, False, 0, (1.0, 0.0, 0.0), 0)
    shard = worker.Shard(job)
    s, obs = shard.observe(dark=False)
    x = s.pos[:, :1] + c.grid[None, :, 0]
    top = np.clip(np.ceil((x - 1.0) / 0.31 - 1e-9), 0, None) * 0.13
    np.testing.assert_allclose(obs["heightmap"], np.clip(s.pos[:, 2:3] - top - 0.3, -1, 1), atol=1e-5)
    _, dark = shard.observe(dark=True)
    assert not dark["heightmap"].any()


def test_a_missing_or_mismatched_controller_json_names_the_field(meta, shipped, tmp_path):
    with pytest.raises(export.ControllerJsonError, match="no such file"):
        export.read_metadata(tmp_path)

    def broken(change) -> str:
        m = copy.deepcopy(meta)
        change(m)
        (tmp_path / "controller.json").write_text(json.dumps(m))
        return tmp_path

    with pytest.raises(export.ControllerJsonError, match="field 'version' is 99"):
        export.read_metadata(broken(lambda m: m.update(version=99)))
    with pytest.raises(export.ControllerJsonError, match="field 'default_joint_pos' has 12 entries but joint_order "
                                                         "has 11"):
        export.read_metadata(broken(lambda m: m["joint_order"].pop()))
    with pytest.raises(export.ControllerJsonError, match="field 'pd' is missing"):
        export.read_metadata(broken(lambda m: m.pop("pd")))
    with pytest.raises(export.ControllerJsonError, match="field 'history.length'"):
        export.read_metadata(broken(lambda m: m["history"].update(length=5)))
    m = copy.deepcopy(meta)
    m["joint_order"][0] = "FL_hip_yaw_joint"
    with pytest.raises(ContractError, match="'joint_order' names 'FL_hip_yaw_joint'"):
        check_model(from_metadata(m), mujoco.MjModel.from_xml_path(XML))
    from mbc_rl.sim2sim.cli import main

    shutil.copy(shipped / "controller.onnx", tmp_path)
    with pytest.raises(export.ControllerJsonError, match="version"):
        main(["--controller", str(broken(lambda m: m.update(version=1))), "--num-robots", "1", "--duration", "2", "--mode", "on",
              "--out", str(tmp_path / "out")])
