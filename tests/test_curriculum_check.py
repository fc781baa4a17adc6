"""scripts/curriculum_check.py: robots held on one terrain type and row, episodes split by their x command."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]


def check(*extra: str) -> dict:
    cmd = [sys.executable, "scripts/curriculum_check.py", "--type", "stairs_up", "--level", "3", "--num-envs", "4",
           "--steps", "60", "--set", "termination.episode_length_s=0.5", *extra]
    result = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600,
                            env={**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout)


@pytest.mark.parametrize("commands, forward, backward", [("(0.5,1.0)", True, False), ("(-1.0,-0.5)", False, True)])
def test_held_robots_stay_on_their_row_and_are_split_by_command(commands, forward, backward):
    out = check("--set", f"commands.lin_vel_x={commands}")
    assert out["type"] == "stairs_up" and out["mean_level_before"] == out["mean_level_after"] == 3.0
    assert out["all"]["episodes"] >= 8  # 0.5 s episodes: each robot ends at least two in 60 steps
    assert out["all"]["promoted"] == 0.0  # nobody walks half a tile (4 m) in 0.5 s
    assert 0.0 <= out["heading"]["off_heading_walking_share"] <= out["heading"]["off_heading_share"] <= 1.0
    assert (out["forward"]["episodes"] == out["all"]["episodes"]) is forward
    assert (out["backward_at_some_time"]["episodes"] == out["all"]["episodes"]) is backward


def load_script():
    spec = importlib.util.spec_from_file_location("curriculum_check", REPO / "scripts" / "curriculum_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_noise_std_reads_the_checkpoints_own_std_and_names_bad_input():
    from mbc_rl.checkpoint import action_noise_std

    stage1 = str(REPO / "resources/policies/go2_mbc/stage1.pt")
    std = action_noise_std("train", stage1, "cpu")
    state = torch.load(stage1, map_location="cpu", weights_only=False)
    assert torch.equal(std, state["actor_state_dict"]["distribution.std_param"])
    assert std.shape == (12,) and 0.05 < float(std.min()) and float(std.max()) < 1.5
    assert action_noise_std(None, stage1, "cpu") is None
    assert float(action_noise_std("0.3", stage1, "cpu")) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="'train' or a number"):
        action_noise_std("lots", stage1, "cpu")
    with pytest.raises(ValueError, match="stage-1 checkpoint"):
        action_noise_std("train", str(REPO / "resources/policies/go2_mbc/stage2.pt"), "cpu")


def test_action_noise_changes_the_walk():
    calm, noisy = check(), check("--noise-std", "2.0")
    assert calm["noise_std"] is None and noisy["noise_std"] == "2.0"
    assert calm["all"]["episodes"] >= 8 and noisy["all"]["episodes"] >= 8
    assert noisy["all"]["walked_m"] != calm["all"]["walked_m"]  # the same seed: only the noise differs


def test_heading_counts_find_robots_that_walk_off_their_heading():
    from types import SimpleNamespace

    cc = load_script()
    env = SimpleNamespace(commands=torch.tensor([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]),
                          heading_target=torch.tensor([0.0, 0.0, 3.0, 0.0]), yaw=torch.tensor([0.1, 1.0, -3.0, 2.0]),
                          base_lin_vel=torch.tensor([[1.0, 0, 0], [1.0, 0, 0], [0.2, 0, 0], [1.0, 0, 0]]),
                          lin_vel_in_heading_frame=lambda: torch.tensor([[0.9, 0], [0.5, 0], [0.1, 0], [0.7, 0]]))
    # robot 0 on its heading; 1 walks 1 rad off it; 2 is 0.28 rad off across the +-pi seam; 3 has no walking command
    counts = cc.heading_counts(env)
    torch.testing.assert_close(counts, torch.tensor([3.0, 1.0, 1.0, 1.5]))
    summary = cc.heading_summary(counts)
    assert summary["off_heading_share"] == summary["off_heading_walking_share"] == pytest.approx(1 / 3, abs=1e-3)
    assert summary["progress_along_heading_mps"] == 0.5
