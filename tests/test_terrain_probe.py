"""scripts/terrain_probe.py: the probes score what the inputs hold, on robots they were not fitted on."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.terrain_probe import mlp_probe, ridge_probe, split_rows, targets  # noqa: E402


def synthetic(num_robots: int = 40, steps: int = 100):
    torch.manual_seed(0)
    env_of_row = torch.arange(num_robots).repeat(steps)
    x = torch.randn(num_robots * steps, 45)
    held = torch.cat([x[:, :6] @ torch.randn(6, 3), torch.randn(len(x), 3)], dim=1)  # 3 read from x, 3 noise
    train = env_of_row < int(0.8 * num_robots)
    fit, val = split_rows(train, env_of_row, 0.125)
    return x, held, env_of_row, train, fit, val


def test_the_validation_rows_are_other_robots_than_the_fit_rows():
    _, _, env_of_row, train, fit, val = synthetic()
    assert set(env_of_row[fit].tolist()).isdisjoint(env_of_row[val].tolist())
    assert ((fit | val) == train).all() and val.any()


def test_a_target_the_inputs_hold_scores_near_one_and_noise_near_zero():
    x, y, _, train, fit, val = synthetic()
    for scores in (ridge_probe(x, y, fit, val, ~train)["test"], mlp_probe(x, y, fit, val, ~train, 400, 0)["test"]):
        assert scores[:3].min() > 0.9
        assert scores[3:].max() < 0.05


def test_flat_ground_has_no_rise_ahead_of_any_foot(one_thread):
    import envs

    env = envs.make_env("go2_flat", num_envs=2, device="cpu")
    out = targets(env)
    assert out["rise_ahead"].shape == (2, 12) and out["foot_ground_vs_base"].shape == (2, 4)
    assert out["rise_ahead"].abs().max() == 0.0 and out["foot_ground_vs_base"].abs().max() == 0.0
