"""scripts/reward_rates.py: a robot that stands under the 1 m/s command is scored as stalled, by the env's reward
settings and by each variant's, and a variant that weighs a term whose state the env does not keep is refused."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch

from configs import terrain as layouts
from mbc_rl.rollout import make_protocol_env
from tests.fake_env import ConstantActions

REPO = Path(__file__).resolve().parents[1]


def load_script():
    spec = importlib.util.spec_from_file_location("reward_rates", REPO / "scripts" / "reward_rates.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_standing_robot_is_stalled_and_each_variant_prices_it(one_thread):
    script = load_script()
    steps, settle = 100, 60  # the spawn drop rocks the standing robot for about a second (Kd 1)
    env = make_protocol_env("go2_mbc", 2, "cpu", layouts.flat(), steps)
    out = script.reward_rates(env, ConstantActions(torch.zeros(2, 12)), steps, ["rewards.tracking_sigma=0.25"], settle)
    assert out["samples"] == {"stalled": 2 * (steps - settle), "moving": 0} and out["ended"] == 0
    env_rates, table = out["variants"]["env"], out["variants"]["rewards.tracking_sigma=0.25"]
    # v ~ 0 under v_cmd = 1: 1.5 exp(-1 / (2 sigma)) per second
    sigma = env.cfg.rewards.tracking_sigma
    assert env_rates["stalled"]["terms"]["tracking_lin_vel"] == pytest.approx(1.5 * math.exp(-1 / (2 * sigma)), rel=0.1)
    assert table["stalled"]["terms"]["tracking_lin_vel"] == pytest.approx(1.5 * math.exp(-2.0), rel=0.05)
    assert env_rates["stalled"]["terms"]["action_rate"] == 0.0  # the same action every step
    assert env_rates["stalled"]["total"] == pytest.approx(sum(env_rates["stalled"]["terms"].values()), abs=1e-3)
    assert env_rates["moving_minus_stalled"] == pytest.approx(-env_rates["stalled"]["total"])


def test_a_variant_weighing_an_untracked_term_names_the_fix(one_thread):
    script = load_script()
    overrides = {"rewards.scales.feet_clearance": 0.0, "rewards.tracking_frame": "base"}
    env = make_protocol_env("go2_mbc", 1, "cpu", layouts.flat(), 5, overrides=overrides)
    with pytest.raises(SystemExit, match="--set rewards.scales.feet_clearance"):
        script.variant_rewards(env, "rewards.scales.feet_clearance=-1.0")
    with pytest.raises(SystemExit, match="--set rewards.tracking_frame=heading"):
        script.variant_rewards(env, "rewards.tracking_frame=heading")
