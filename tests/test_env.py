"""The Go2 env on Warp's CPU device: PD and delay, randomization, resets, terminations, observation
groups, registry, faults, determinism, and the standing tests that prove model, PD and gravity."""

import math

import numpy as np
import pytest
import torch
import warp as wp

import envs
from envs.rotations import roll_pitch_yaw
from envs import rewards as R
from envs.sim import pd_torque_kernel

SMALL_TERRAIN = {"terrain.num_rows": 2, "terrain.num_cols": 4, "terrain.tile_size": 4.0, "terrain.border_size": 2.0,
                 "terrain.platform_size": 1.5}


def flat_env(num_envs=8, **overrides):
    return envs.make_env("go2_flat", num_envs=num_envs, device="cpu", **overrides)


def test_pd_torque_and_delay():
    n, j = 2, 12
    qpos = np.zeros((n, 19), np.float32)
    qvel = np.zeros((n, 18), np.float32)
    qpos[:, 7:] = 0.1
    qvel[:, 6:] = 2.0
    prev, new = np.full((n, j), 0.5, np.float32), np.full((n, j), 1.5, np.float32)
    kp, kd, strength = np.full((n, j), 40.0, np.float32), np.full((n, j), 1.0, np.float32), np.full((n, j), 0.9, np.float32)
    limits = np.array([23.7, 23.7, 45.43] * 4, np.float32)
    delay = np.array([2, 0], np.int32)
    ctrl, torque = wp.zeros((n, j), dtype=float, device="cpu"), wp.zeros((n, j), dtype=float, device="cpu")
    arr = lambda a, dt=float: wp.array(a, dtype=dt, device="cpu")  # noqa: E731
    for substep, expect_prev in ((1, [True, False]), (2, [False, False])):
        wp.launch(pd_torque_kernel, dim=(n, j), device="cpu",
                  inputs=[arr(qpos), arr(qvel), arr(prev), arr(new), arr(delay, int), substep, arr(kp), arr(kd),
                          arr(strength), arr(limits)], outputs=[ctrl, torque])
        out = torque.numpy()
        for w in range(n):
            target = 0.5 if expect_prev[w] else 1.5
            expected = np.clip(0.9 * (40.0 * (target - 0.1) - 1.0 * 2.0), -limits, limits)
            np.testing.assert_allclose(out[w], expected, rtol=1e-6)
        np.testing.assert_array_equal(ctrl.numpy(), out)
    # new target 1.5 - 0.1 = 1.4 rad: 0.9 * (56 - 2) = 48.6 N m is clipped to each joint's limit
    assert np.allclose(out[1], limits)


def test_observation_groups_shapes_dtypes_spaces():
    env = flat_env(4)
    obs = env.get_observations()
    expected = {"proprio": 45, "proprio_history": 45 * env.cfg.obs.history_length, "privileged": 23,
                "heightmap": env.heightmap_sensor.num_points}
    assert {k: v.shape for k, v in obs.items()} == {k: torch.Size([4, d]) for k, d in expected.items()}
    for v in obs.values():
        assert v.dtype == torch.float32 and v.device.type == "cpu"
    assert set(env.single_observation_space.spaces) == set(expected)
    assert env.single_observation_space["heightmap"].shape == (expected["heightmap"],)
    assert env.single_action_space.shape == (12,)
    obs2, rew, done, extras = env.step(torch.zeros(4, 12))
    assert rew.shape == (4,) and done.shape == (4,) and done.dtype == torch.bool
    assert extras["time_outs"].shape == (4,)
    # the history's newest frame is the current proprio frame
    torch.testing.assert_close(obs2["proprio_history"][:, -45:], obs2["proprio"])


def test_registry():
    assert {"go2_mbc", "go2_flat"} <= set(envs.list_tasks())
    with pytest.raises(KeyError, match="go2_flat"):
        envs.make_env("no_such_task", num_envs=1)
    with pytest.raises(KeyError, match="valid: .*nconmax"):
        envs.make_env_cfg("go2_flat", **{"sim.nconmaxx": 3})
    cfg = envs.make_env_cfg("go2_mbc", stage=2, **{"terrain.num_rows": 3})
    assert cfg.terrain.num_rows == 3 and "gap" in cfg.terrain.mix
    with pytest.raises(ValueError, match="stage"):
        envs.make_env_cfg("go2_mbc", stage=3)


def test_randomization_ranges_and_privileged_report():
    env = flat_env(256)
    r, c = env.randomizer, env.cfg.randomization
    assert r.added_mass.min() >= c.added_mass[0] and r.added_mass.max() <= c.added_mass[1]
    assert r.friction.min() >= c.friction[0] and r.friction.max() <= c.friction[1]
    assert r.motor_strength.min() >= 0.8 and r.motor_strength.max() <= 1.2
    assert r.kp_factor.min() >= 0.8 and r.kd_factor.max() <= 1.2
    assert r.delay_steps.min() >= 0 and r.delay_steps.max() == 4  # 20 ms at 5 ms physics steps
    assert r.com_offset.abs().max() <= c.com_offset[1] * c.com_offset_scale + 1e-6
    assert r.added_mass.std() > 0.5  # really random per env
    sim, b = env.sim, env.base_body
    torch.testing.assert_close(sim.body_mass[:, b], sim.default_body_mass[b] + r.added_mass)
    torch.testing.assert_close(sim.body_ipos[:, b], sim.default_body_ipos[b] + r.com_offset)
    torch.testing.assert_close(sim.geom_friction[:, env.terrain_geoms, 0], r.friction[:, None].expand(-1, len(env.terrain_geoms)))
    torch.testing.assert_close(sim.kp, env.cfg.control.kp * r.kp_factor[:, None].expand(-1, 12))
    torch.testing.assert_close(sim.motor_strength, r.motor_strength)
    e_t = env.get_observations()["privileged"][:, envs.PRIV_ENV]
    torch.testing.assert_close(e_t[:, 0], r.added_mass)
    torch.testing.assert_close(e_t[:, 4], r.friction)
    torch.testing.assert_close(e_t[:, 5:17], r.motor_strength)
    torch.testing.assert_close(e_t[:, 19], r.delay_steps.float() / 4)


def test_partial_reset_touches_only_those_envs():
    env = flat_env(6)
    for _ in range(5):
        env.step(0.3 * torch.randn(6, 12))
    before_q, before_len = env.sim.qpos.clone(), env.episode_length_buf.clone()
    ids = torch.tensor([1, 4])
    env.reset_idx(ids)
    keep = torch.tensor([0, 2, 3, 5])
    torch.testing.assert_close(env.sim.qpos[keep], before_q[keep])
    assert torch.equal(env.episode_length_buf[keep], before_len[keep])
    assert torch.all(env.episode_length_buf[ids] == 0)
    torch.testing.assert_close(env.sim.qpos[ids, 2], env.origins[ids, 2] + env.cfg.init_state.base_height)
    assert torch.all(env.sim.qvel[ids] == 0)


def test_termination_rules():
    env = flat_env(3)
    env.step(torch.zeros(3, 12))
    roll = 1.4  # beyond the paper's 1.3 rad
    env.sim.qpos[0, 3:7] = torch.tensor([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    env.episode_length_buf[1] = env.max_episode_length - 1
    _, rew, done, extras = env.step(torch.zeros(3, 12))
    assert done.tolist() == [True, True, False]
    assert extras["time_outs"].tolist() == [False, True, False]
    assert env.episode_length_buf[0] == 0 and env.episode_length_buf[2] == 2
    assert env.rewards.finished_count.item() == 2  # both finished episodes wait for the next episode log
    while env._step_count % env.cfg.episode_log_interval != 0:
        _, _, _, extras = env.step(torch.zeros(3, 12))
    assert extras["log"]["/Episode_Reward/termination"].item() < 0
    assert extras["log"]["/Curriculum/level_flat"].item() == env.curriculum.mean_level().item()  # one type here


def test_random_actions_no_nan_on_stage2_terrain():
    env = envs.make_env("go2_mbc", num_envs=64, device="cpu", stage=2, **SMALL_TERRAIN)
    for _ in range(200):
        obs, rew, done, _ = env.step(torch.randn(64, 12, generator=torch.Generator().manual_seed(0)))
        assert torch.isfinite(rew).all()
        assert all(torch.isfinite(v).all() for v in obs.values())
    assert env.nan_resets.item() == 0


def test_injected_nan_resets_that_world_only():
    env = flat_env(4)
    for _ in range(3):
        env.step(torch.zeros(4, 12))
    env.sim.qvel[2, 8] = float("nan")
    _, _, done, extras = env.step(torch.zeros(4, 12))
    assert done.tolist() == [False, False, True, False]
    assert env.nan_resets.item() == 1 and extras["log"]["/Faults/nan_resets"].item() == 1
    assert torch.isfinite(env.sim.qvel).all()
    assert env.episode_length_buf.tolist() == [4, 4, 0, 4]


def test_blown_up_world_is_reset_as_a_fault():
    env = flat_env(3)
    env.step(torch.zeros(3, 12))
    env.sim.qvel[0, 10] = 5.0 * env.cfg.sim.fault_velocity  # finite, but no Go2 joint turns this fast
    _, rew, done, extras = env.step(torch.zeros(3, 12))
    assert done.tolist() == [True, False, False] and extras["time_outs"][0]
    assert env.unstable_resets.item() == 1 and env.nan_resets.item() == 0
    assert rew.abs().max() < 1.0 and env.sim.qvel.abs().max() < env.cfg.sim.fault_velocity


def test_a_faulted_world_pays_no_foot_speed_for_its_jump_to_the_defaults():
    env = flat_env(3, **{"randomization.push_vel_xy": 0.0})
    for _ in range(5):
        env.step(torch.zeros(3, 12))
    env.sim.qvel[2, 10] = 5.0 * env.cfg.sim.fault_velocity
    before = env.rewards.episode_sums["feet_clearance"].clone()
    _, rew, done, _ = env.step(torch.zeros(3, 12))
    assert done.tolist() == [False, False, True] and env.unstable_resets.item() == 1
    assert env.foot_speed_xy[2].abs().max() == 0.0  # its feet moved by the reset, not by walking
    assert (before - env.rewards.episode_sums["feet_clearance"]).abs().max() < 0.01 and rew.abs().max() < 1.0


def test_overflow_is_reported_with_the_field_to_raise():
    env = flat_env(4, **{"sim.nconmax": 1, "sim.fault_check_interval": 1})
    with pytest.warns(RuntimeWarning, match=r"of 4 worlds since the last check \(fix: sim.nconmax"):
        for _ in range(30):  # the robots land on their feet after ~10 steps
            _, _, _, extras = env.step(torch.zeros(4, 12))
            shares = {k: v.item() for k, v in extras["log"].items() if k.startswith("/Faults/overflow_")}
            if shares:
                assert all(0.0 < v <= 1.0 for v in shares.values())
                break
    assert shares, "no overflow share was logged"


def test_same_seed_same_rollout():
    def rollout(seed):
        env = flat_env(4, seed=seed)
        g = torch.Generator().manual_seed(1)
        for _ in range(15):
            obs, rew, _, _ = env.step(0.5 * torch.randn(4, 12, generator=g))
        return obs, rew

    (o1, r1), (o2, r2), (o3, _) = rollout(3), rollout(3), rollout(4)
    for k in o1.keys():
        torch.testing.assert_close(o1[k], o2[k], rtol=0, atol=0)
    torch.testing.assert_close(r1, r2, rtol=0, atol=0)
    assert not torch.equal(o1["privileged"], o3["privileged"])


def test_heightmap_switch_through_env():
    env = flat_env(3)
    mask = torch.tensor([True, False, True])
    env.set_heightmap_available(mask)
    obs, *_ = env.step(torch.zeros(3, 12))
    assert torch.all(obs["heightmap"][1] == 0) and obs["heightmap"][0].abs().sum() > 0
    env.set_heightmap_available(torch.ones(3, dtype=torch.bool))
    obs, *_ = env.step(torch.zeros(3, 12))
    assert obs["heightmap"][1].abs().sum() > 0


def test_random_sensor_failures_darken_the_map_from_their_start_and_a_reset_draws_anew():
    # stage 2 trained with drop-outs (`perception_failure.mode=random`): every episode fails at 0.05-0.06 s here
    env = flat_env(4, **{"perception_failure.mode": "random", "perception_failure.fraction": 1.0,
                         "perception_failure.start_range_s": (0.05, 0.06)})
    obs, *_ = env.step(torch.zeros(4, 12))  # episode time 0.02 s: before every window
    assert torch.all(obs["heightmap"].abs().sum(dim=1) > 0) and env.perception.available.all()
    for _ in range(3):  # 0.08 s
        obs, *_ = env.step(torch.zeros(4, 12))
    assert torch.all(obs["heightmap"] == 0) and not env.perception.available.any()
    env.reset_idx(torch.tensor([0]))  # a new episode: its window is drawn again, from its own start
    obs, *_ = env.step(torch.zeros(4, 12))
    assert 0.05 <= env.perception.off_start[0] <= 0.06
    assert obs["heightmap"][0].abs().sum() > 0 and torch.all(obs["heightmap"][1:] == 0)


def test_standing_on_flat_ground_for_5s():
    env = flat_env(16, **{"randomization.push_vel_xy": 0.0})
    heights, tilts = [], []
    for _ in range(int(5.0 / env.dt)):
        _, _, done, _ = env.step(torch.zeros(16, 12))
        assert not done.any(), "a standing Go2 fell or touched the ground with its base"
        heights.append(env.base_pos[:, 2].clone())
        tilts.append(torch.maximum(env.roll.abs(), env.pitch.abs()))
    final_h = heights[-1]
    assert final_h.min() > 0.24 and final_h.max() < 0.36, final_h
    assert torch.stack(tilts[-50:]).max() < 0.1
    assert env.base_lin_vel.norm(dim=1).max() < 0.1


def test_go2_rests_on_stair_treads():
    overrides = {**SMALL_TERRAIN, "terrain.mix": {"stairs_up": 1.0}, "terrain.difficulty": 1.0,
                 "terrain.curriculum": False, "randomization.push_vel_xy": 0.0, "init_state.spawn_xy_range": 0.0,
                 "init_state.joint_pos_range": (1.0, 1.0), "rewards.swing_lookahead": 0.1}
    env = envs.make_env("go2_mbc", num_envs=4, device="cpu", **overrides)
    # put each robot on the steps, 1.1 m from its tile centre (past the spawn platform)
    xy = env.origins[:, :2] + torch.tensor([1.1, 0.0])
    ground = torch.as_tensor(env.terrain.height_at(xy.numpy()), dtype=torch.float32)
    env.sim.qpos[:, 0:2] = xy
    env.sim.qpos[:, 2] = ground + 0.36
    env.sim.qpos[:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    for _ in range(100):
        env.step(torch.zeros(4, 12))
    feet = env.sim.geom_xpos[:, env.foot_geoms]  # [N, 4, 3]
    tread = torch.as_tensor(env.terrain.height_at(feet[..., :2].numpy()), dtype=torch.float32)
    radius = 0.022
    assert (feet[..., 2] - radius - tread).min() > -0.01, "a foot sank below the tread"
    # the env's own clearance reads the same ground (its hfield sampler) and the model's foot radius
    torch.testing.assert_close(env.foot_clearance(), feet[..., 2] - radius - tread, atol=2e-3, rtol=0)
    assert env.foot_clearance().abs().max() < 0.01, "a resting foot is on its tread"
    # the reward's clearance looks 0.1 m ahead along the heading (every 0.05 m): measured from the next tread up
    yaw = roll_pitch_yaw(env.base_quat)[2]
    heading = torch.stack([torch.cos(yaw), torch.sin(yaw)], dim=1)[:, None, :]
    ahead = lambda f: torch.stack([torch.as_tensor(env.terrain.height_at((f[..., :2] + d * heading).numpy()),  # noqa
                                                   dtype=torch.float32) for d in (0.0, 0.05, 0.1)]).amax(dim=0)
    torch.testing.assert_close(env.foot_clearance(lookahead=True), feet[..., 2] - radius - ahead(feet), atol=2e-3,
                               rtol=0)
    # a foot held 2 cm above a tread, 3 cm before the riser up ahead of it, reads 2 cm without and 2 cm - rise with
    line = xy[:1] + torch.linspace(0.0, 2.0, 401)[:, None] * heading[0]  # every 5 mm along the heading
    h = torch.as_tensor(env.terrain.height_at(line.numpy()), dtype=torch.float32)
    k = int(torch.nonzero(h > h[0] + 0.05)[0])  # just past the first riser up (its face within 1 cm before)
    rise = (h[k + 8] - h[k - 8]).item()
    held = feet.clone()
    held[0, :, :2] = line[k - 8]
    held[0, :, 2] = h[k - 8] + radius + 0.02
    env.sim.geom_xpos[:, env.foot_geoms] = held
    assert env.foot_clearance()[0] == pytest.approx(torch.full((4,), 0.02), abs=2e-3)
    assert env.foot_clearance(lookahead=True)[0] == pytest.approx(torch.full((4,), 0.02 - rise), abs=2e-3)
    r, p, _ = roll_pitch_yaw(env.base_quat)
    assert r.abs().max() < 0.5 and p.abs().max() < 0.5


def test_feet_at_edge_are_stance_feet_beside_a_gap_and_kept_only_when_weighted():
    assert not flat_env(1)._track_edges and flat_env(1)._reward_state().feet_at_edge is None  # off by default
    overrides = {**SMALL_TERRAIN, "terrain.mix": {"gap": 1.0}, "terrain.difficulty": 1.0, "terrain.curriculum": False,
                 "randomization.push_vel_xy": 0.0, "init_state.spawn_xy_range": 0.0, "rewards.scales.feet_edge": -1.0}
    env = envs.make_env("go2_mbc", num_envs=2, device="cpu", **overrides)
    assert env._track_edges
    for _ in range(40):  # land on the spawn platform and settle
        env.step(torch.zeros(2, 12))
    assert not env.feet_at_edge().any(), "the spawn platform has no rim under a standing robot"
    rim = env.terrain.tile(0, 0).params["rings"][0]  # the first gap's near edge, m from the tile centre along +x
    feet = env.sim.geom_xpos[:, env.foot_geoms].clone()
    feet[0, :, :2] = env.origins[0, :2] + torch.tensor([rim - 0.03, 0.0])  # 3 cm before the rim: within 5 cm
    feet[1, :, :2] = env.origins[1, :2] + torch.tensor([rim - 0.10, 0.0])  # 10 cm before it: solid ground around
    env.sim.geom_xpos[:, env.foot_geoms] = feet
    env.foot_forces[:, :, 2] = 50.0
    assert env.feet_at_edge().tolist() == [[True] * 4, [False] * 4]
    env.foot_forces[0, :2] = 0.0  # two feet in the air: a swing over the rim is what the term wants
    assert env.feet_at_edge()[0].tolist() == [False, False, True, True]
    s = env._reward_state()
    assert R._reward_feet_edge(s, env.cfg.rewards).tolist() == [2.0, 0.0]


def test_feet_air_time_times_a_drop_and_pays_its_landings():
    env = flat_env(4, **{"randomization.push_vel_xy": 0.0, "init_state.base_height": 0.62,
                         "rewards.scales.feet_air_time": 1.0, "commands.lin_vel_x": (1.0, 1.0)})
    assert not flat_env(1)._track_air_time  # the paper's reward set keeps no swing timers
    first_landing = torch.zeros(4, 4)
    last_down = torch.zeros(4, 4)  # step of each foot's last contact (0: the spawn)
    expected = torch.zeros(4)
    for step in range(1, 51):
        env.step(torch.zeros(4, 12))
        air = (step - last_down) * env.dt  # in the air since its last contact, this step included
        expected += ((air - 0.5) * env.touchdown).sum(dim=1) * env.dt
        first_landing = torch.where(env.touchdown & (first_landing == 0), air, first_landing)
        last_down = torch.where(env.in_contact, torch.full_like(last_down, step), last_down)
    # dropped 0.2 m above standing height: every foot first lands after ~0.2 s in the air (the front ones bounce)
    assert first_landing.min() >= 0.1 and first_landing.max() <= 0.4, first_landing
    assert env.feet_air_time.abs().max() < 1e-6 and env.in_contact.all(), "a standing robot's feet stay down"
    # each landing paid its (air time - 0.5 s), times weight x dt
    torch.testing.assert_close(env.rewards.episode_sums["feet_air_time"], expected, atol=1e-5, rtol=0)
    assert (expected < 0).all()  # short hops cost: the term wants swings longer than 0.5 s


def test_feet_clearance_reads_the_feet_between_steps_and_keeps_nothing_when_off():
    assert flat_env(1)._track_clearance  # on by default (the shipped stage 1 trained with it)
    assert not flat_env(1, **{"rewards.scales.feet_clearance": 0.0})._track_clearance  # the paper's set keeps no xy
    env = flat_env(2, **{"randomization.push_vel_xy": 0.0, "rewards.scales.feet_clearance": -2.0})
    feet = lambda: env.sim.geom_xpos[:, env.foot_geoms, :2].clone()  # noqa: E731
    for _ in range(60):  # land from the spawn and settle
        env.step(torch.zeros(2, 12))
    shove = torch.zeros(2, 12)
    shove[1, 1::3] = 4.0  # robot 1 swings its thighs forward: its feet move while low, robot 0 stands
    env.step(shove)
    before = feet()
    torch.testing.assert_close(env.last_foot_xy, before)  # kept at the end of each step
    step_cost_before = env.rewards.episode_sums["feet_clearance"].clone()
    env.step(shove)
    speed = env.foot_speed_xy
    torch.testing.assert_close(speed, torch.norm(feet() - before, dim=2) / env.dt)
    assert speed[0].max() < 0.05 and speed[1].max() > 0.2, speed
    cost = (0.10 - env.foot_clearance()).clamp(min=0.0) * speed  # the reward read this step's clearance
    torch.testing.assert_close(env.rewards.episode_sums["feet_clearance"] - step_cost_before, -2.0 * cost.sum(1) * env.dt)
    step_cost = env.rewards.episode_sums["feet_clearance"]
    assert step_cost[1] < step_cost[0] <= 0.0  # the swinging robot pays, weight x shortfall x speed x dt
    env._reset_masked(torch.tensor([False, True]))  # robot 1 respawns: its first step has no xy of its own yet
    env.step(torch.zeros(2, 12))
    assert env.foot_speed_xy[1].abs().max() == 0.0


def test_the_heading_frame_measures_progress_along_the_heading_target():
    env = flat_env(2, **{"rewards.tracking_frame": "heading"})
    env.heading_target[:] = torch.tensor([0.0, math.pi / 2])  # +x and +y
    env.sim.qvel[:, 0:2] = torch.tensor([[0.6, 0.0], [0.6, 0.0]])  # both move along world +x
    torch.testing.assert_close(env.lin_vel_in_heading_frame(), torch.tensor([[0.6, 0.0], [0.0, -0.6]]), atol=1e-6, rtol=0)
    base = flat_env(1, **{"rewards.tracking_frame": "base"})  # computed only where the reward tracks it
    assert env._reward_state().lin_vel_heading_xy is not None and base._reward_state().lin_vel_heading_xy is None
    with pytest.raises(ValueError, match="heading_command"):
        flat_env(1, **{"rewards.tracking_frame": "heading", "commands.heading_command": False})


def test_a_reset_robots_first_observation_carries_the_heading_controllers_yaw_rate():
    """The first frame fills all history frames: it must not carry the random yaw-rate draw the controller replaces."""
    from envs.rotations import wrap_to_pi

    env = flat_env(6, **{"obs.noise.enabled": False})
    env.step(torch.zeros(6, 12))
    env.reset_idx(torch.tensor([1, 4]))
    yaw = roll_pitch_yaw(env.sim.qpos[:, 3:7])[2]
    expected = torch.clamp(env.cfg.commands.heading_stiffness * wrap_to_pi(env.heading_target - yaw), -1.0, 1.0)
    torch.testing.assert_close(env.commands[:, 2], expected)
    obs = env.reset()
    yaw = roll_pitch_yaw(env.sim.qpos[:, 3:7])[2]
    expected = torch.clamp(env.cfg.commands.heading_stiffness * wrap_to_pi(env.heading_target - yaw), -1.0, 1.0)
    torch.testing.assert_close(obs["proprio"][:, 8], expected * env.cfg.obs.scales.command_yaw)
