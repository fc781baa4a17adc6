"""Each reward term of the table "Reward Functions" on hand-built states, against hand-computed values."""

import math

import pytest
import torch

from configs.env import RewardCfg
from envs import rewards as R

DEFAULT = torch.tensor([0.0, 0.8, -1.5] * 2 + [0.0, 1.0, -1.5] * 2)


def make_state(**kw) -> R.RewardState:
    n = 2
    z = lambda *s: torch.zeros(n, *s)  # noqa: E731
    fields = dict(
        base_lin_vel=z(3), base_ang_vel=z(3), projected_gravity=torch.tensor([[0.0, 0.0, -1.0]] * n),
        commands=z(3), joint_pos=DEFAULT.repeat(n, 1), joint_vel=z(12), last_joint_vel=z(12),
        default_joint_pos=DEFAULT, soft_joint_limits=torch.tensor([[-1.0, 1.0]] * 12) * 3,
        actions=z(12), last_actions=z(12), torques=z(12), last_torques=z(12), foot_forces=z(4, 3),
        base_force=z(3), head_force=z(3), terminated=torch.zeros(n, dtype=torch.bool), dt=0.02,
        foot_clearance=z(4), foot_speed_xy=z(4),  # feet planted: feet_clearance (on by default) charges nothing
    )
    fields.update(kw)
    fields.setdefault("lin_vel_heading_xy", fields["base_lin_vel"][:, :2])  # facing its heading target: frames agree
    return R.RewardState(**fields)


CFG = RewardCfg(tracking_frame="base")  # these states carry the base-frame velocity; the heading test builds its own


def test_tracking_lin_vel():
    s = make_state(commands=torch.tensor([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0]]),
                   base_lin_vel=torch.tensor([[0.5, 0.5, 9.0], [0.5, 0.0, 0.0]]))
    expected = torch.tensor([math.exp(-0.5 / (2 * CFG.tracking_sigma)), 1.0])
    torch.testing.assert_close(R._reward_tracking_lin_vel(s, CFG), expected)


def test_tracking_lin_vel_in_the_heading_frame_pays_nothing_for_walking_off_the_heading():
    cmd = torch.tensor([[1.0, 0.0, 0.0]] * 2)
    forward = torch.tensor([[1.0, 0.0, 0.0]] * 2)  # both walk 1 m/s straight ahead in their own frame ...
    s = make_state(commands=cmd, base_lin_vel=forward, lin_vel_heading_xy=torch.tensor([[1.0, 0.0], [0.0, 1.0]]))
    base = R._reward_tracking_lin_vel(s, CFG)
    heading = R._reward_tracking_lin_vel(s, RewardCfg(tracking_frame="heading"))
    torch.testing.assert_close(base, torch.ones(2))  # ... which the base frame pays in full
    torch.testing.assert_close(heading, torch.tensor([1.0, math.exp(-2.0 / (2 * CFG.tracking_sigma))]))  # robot 1 walks across it


def test_an_unknown_tracking_frame_is_an_error():
    with pytest.raises(ValueError, match="tracking_frame"):
        R.RewardManager(RewardCfg(tracking_frame="world"), 0.02, 2, torch.device("cpu"))


def test_tracking_ang_vel():
    s = make_state(commands=torch.tensor([[0, 0, 1.0], [0, 0, 0.0]]), base_ang_vel=torch.tensor([[5, 5, 0.5], [0, 0, 0.0]]))
    torch.testing.assert_close(R._reward_tracking_ang_vel(s, CFG), torch.tensor([math.exp(-0.25 / CFG.tracking_sigma), 1.0]))


def test_lin_vel_z_and_ang_vel_xy():
    s = make_state(base_lin_vel=torch.tensor([[1.0, 2.0, 3.0], [0, 0, -0.5]]),
                   base_ang_vel=torch.tensor([[1.0, 2.0, 3.0], [0.5, 0, 0]]))
    torch.testing.assert_close(R._reward_lin_vel_z(s, CFG), torch.tensor([9.0, 0.25]))
    torch.testing.assert_close(R._reward_ang_vel_xy(s, CFG), torch.tensor([5.0, 0.25]))


def test_orientation_uses_the_tilt():
    g = torch.tensor([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8]])
    torch.testing.assert_close(R._reward_orientation(make_state(projected_gravity=g), CFG), torch.tensor([0.0, 0.36]))


def test_dof_acc_action_rate_torques():
    jv, ljv = torch.zeros(2, 12), torch.zeros(2, 12)
    jv[0, 0] = 0.2
    a, la = torch.zeros(2, 12), torch.zeros(2, 12)
    a[1, :3] = 1.0
    tau, ltau = torch.zeros(2, 12), torch.zeros(2, 12)
    tau[0, 5], ltau[0, 5] = 3.0, 1.0
    s = make_state(joint_vel=jv, last_joint_vel=ljv, actions=a, last_actions=la, torques=tau, last_torques=ltau)
    torch.testing.assert_close(R._reward_dof_acc(s, CFG), torch.tensor([(0.2 / 0.02) ** 2, 0.0]))
    torch.testing.assert_close(R._reward_action_rate(s, CFG), torch.tensor([0.0, 3.0]))
    torch.testing.assert_close(R._reward_torques(s, CFG), torch.tensor([9.0, 0.0]))
    torch.testing.assert_close(R._reward_delta_torques(s, CFG), torch.tensor([4.0, 0.0]))


def test_collision_counts_base_and_head():
    s = make_state(base_force=torch.tensor([[0.0, 0, 5.0], [0, 0, 0.05]]), head_force=torch.tensor([[1.0, 0, 0], [0, 0, 0]]))
    torch.testing.assert_close(R._reward_collision(s, CFG), torch.tensor([2.0, 0.0]))


def test_hip_pos_and_dof_error():
    q = DEFAULT.repeat(2, 1)
    q[0, 0], q[0, 3] = 0.1, -0.2  # two hips
    q[1, 1] += 0.5  # a thigh: not a hip
    s = make_state(joint_pos=q)
    torch.testing.assert_close(R._reward_hip_pos(s, CFG), torch.tensor([0.05, 0.0]))
    torch.testing.assert_close(R._reward_dof_error(s, CFG), torch.tensor([0.05, 0.25]))


def test_feet_stumble():
    f = torch.zeros(2, 4, 3)
    f[0, 2] = torch.tensor([30.0, 40.0, 10.0])  # |F_hor| = 50 > 4 * 10
    f[1, 1] = torch.tensor([30.0, 0.0, 10.0])  # 30 < 40: no stumble
    torch.testing.assert_close(R._reward_feet_stumble(make_state(foot_forces=f), CFG), torch.tensor([1.0, 0.0]))


def test_termination_and_dof_pos_limits():
    q = DEFAULT.repeat(2, 1)
    limits = torch.tensor([[-1.0, 1.0]] * 12)
    limits[1] = torch.tensor([0.9, 2.0])  # default thigh 0.8 is 0.1 below
    q[1, 2] = 1.3  # calf 0.3 above its limit 1.0
    s = make_state(joint_pos=q, soft_joint_limits=limits, terminated=torch.tensor([True, False]))
    torch.testing.assert_close(R._reward_termination(s, CFG), torch.tensor([1.0, 0.0]))
    # env 0: FL thigh 0.1 below its limit, four calves 0.5 below; env 1: FL calf now 0.3 above instead
    expected0 = 0.1 + 0.5 * 4
    expected1 = 0.1 + 0.3 + 0.5 * 3
    torch.testing.assert_close(R._reward_dof_pos_limits(s, CFG), torch.tensor([expected0, expected1]))


def test_manager_scales_by_dt_and_sums_episodes():
    cfg = RewardCfg()
    mgr = R.RewardManager(cfg, dt=0.02, num_envs=2, device=torch.device("cpu"))
    assert set(mgr.scales) == {n for n, w in vars(cfg.scales).items() if w != 0}
    s = make_state(terminated=torch.tensor([True, False]))
    total = mgr.compute(s)
    # at rest on target: lin 1.5 + ang 0.5 tracking, termination -5 for env 0, dof_pos_limits on the calves
    limits_term = R._reward_dof_pos_limits(s, cfg) * -13.0
    expected = (torch.tensor([2.0 - 5.0, 2.0]) + limits_term) * 0.02
    torch.testing.assert_close(total, expected)
    mgr.finish_episodes(torch.tensor([True, False]))
    log = mgr.episode_log(episode_length_s=20.0)
    assert log["/Episode_Reward/termination"].item() == pytest.approx(-5.0 * 0.02 / 20.0)
    assert log["/Episode_Reward/tracking_lin_vel"].item() == pytest.approx(1.5 * 0.02 / 20.0)
    assert mgr.episode_sums["termination"][0] == 0.0 and mgr.episode_sums["tracking_lin_vel"][1] > 0
    assert mgr.finished_count.item() == 0.0  # the log call starts a new averaging window


def test_unknown_reward_name_is_an_error():
    cfg = RewardCfg()
    from dataclasses import make_dataclass

    Scales = make_dataclass("Scales", [("no_such_term", float, 1.0)])
    cfg.scales = Scales()
    with pytest.raises(KeyError, match="no_such_term"):
        R.RewardManager(cfg, 0.02, 1, torch.device("cpu"))


def test_all_zero_weights_are_an_error():
    cfg = RewardCfg()
    for name in vars(cfg.scales):
        setattr(cfg.scales, name, 0.0)
    with pytest.raises(ValueError, match="every reward weight is zero"):
        R.RewardManager(cfg, 0.02, 1, torch.device("cpu"))


def test_episode_sums_follow_each_env_across_episodes():
    mgr = R.RewardManager(RewardCfg(), dt=0.02, num_envs=2, device=torch.device("cpu"))
    s = make_state(terminated=torch.tensor([False, False]))  # the same state for both envs: the same terms
    for _ in range(4):
        mgr.compute(s)
    one_step = {name: sums[1].item() / 4 for name, sums in mgr.episode_sums.items()}
    mgr.finish_episodes(torch.tensor([False, True]))  # env 1's 4 steps move to the totals, env 0 keeps running
    assert mgr.finished_count.item() == 1.0
    for name, sums in mgr.episode_sums.items():
        assert sums[1] == 0.0 and sums[0].item() == pytest.approx(mgr.finished_sums[name].item(), rel=1e-6)
        assert mgr.finished_sums[name].item() == pytest.approx(4 * one_step[name], rel=1e-6)
        expected = (getattr(R, f"_reward_{name}")(s, mgr.cfg)[1] * mgr.scales[name]).item()
        assert one_step[name] == pytest.approx(expected, rel=1e-5, abs=1e-9)


def test_feet_air_time_pays_long_swings_at_touchdown_under_a_walking_command():
    touchdown = torch.tensor([[True, False, True, False], [True, True, True, True]])
    air = torch.tensor([[0.7, 0.9, 0.2, 0.0], [0.6, 0.6, 0.6, 0.6]])
    walk = torch.tensor([[0.5, 0.0, 0.0], [0.05, 0.05, 1.0]])  # robot 1: |v_xy| < 0.1, turning on the spot
    s = make_state(touchdown=touchdown, air_time=air, commands=walk)
    # robot 0: (0.7 - 0.5) + (0.2 - 0.5); a foot still in the air (0.9 s) pays nothing yet
    torch.testing.assert_close(R._reward_feet_air_time(s, CFG), torch.tensor([-0.1, 0.0]))
    assert RewardCfg().scales.feet_air_time == 0.0  # not in the paper's table: off unless asked for


def test_feet_clearance_charges_a_foot_that_travels_below_the_swing_height():
    clearance = torch.tensor([[0.0, 0.04, 0.10, 0.15], [0.0, 0.0, 0.0, 0.0]])
    speed = torch.tensor([[0.0, 2.0, 2.0, 2.0], [0.5, 0.5, 0.0, 0.0]])
    s = make_state(foot_clearance=clearance, foot_speed_xy=speed)
    # robot 0: a planted foot (speed 0) and feet at or above the 0.10 m target are free; 0.06 m short at 2 m/s
    # robot 1: two feet sliding along the ground at 0.5 m/s, 0.10 m short each
    torch.testing.assert_close(R._reward_feet_clearance(s, CFG), torch.tensor([0.12, 0.10]))
    assert CFG.swing_height_target == 0.10 and RewardCfg().scales.feet_clearance == -1.0  # on: the shipped stage 1


def test_feet_edge_counts_the_feet_standing_on_a_rim():
    at_edge = torch.tensor([[True, False, True, True], [False, False, False, False]])
    torch.testing.assert_close(R._reward_feet_edge(make_state(feet_at_edge=at_edge), CFG), torch.tensor([3.0, 0.0]))
    assert RewardCfg().scales.feet_edge == 0.0  # off: not in the paper's table


def test_only_positive_rewards_clips_the_living_reward_and_still_charges_the_fall():
    """legged_gym's clip: a stalled robot's negative step becomes 0, so a fall (charged after the clip) never pays."""
    cfg = RewardCfg()  # the default
    assert cfg.only_positive_rewards
    mgr = R.RewardManager(cfg, dt=0.02, num_envs=2, device=torch.device("cpu"))
    head = torch.tensor([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0]])  # both press their heads on a riser: collision -20
    s = make_state(head_force=head, terminated=torch.tensor([True, False]))
    total = mgr.compute(s)
    assert total[1].item() == 0.0  # the living step is clipped at 0 ...
    assert total[0].item() == pytest.approx(cfg.scales.termination * 0.02)  # ... the falling one pays the fall
    unclipped = R.RewardManager(RewardCfg(only_positive_rewards=False), dt=0.02, num_envs=2, device=torch.device("cpu")).compute(s)
    # without the clip, one more step pressing on costs more than the whole fall: ending the episode pays
    assert unclipped[1].item() < cfg.scales.termination * 0.02
