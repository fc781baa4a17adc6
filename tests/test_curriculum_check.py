"""scripts/curriculum_check.py: robots held on one terrain type and row, episodes split by their x command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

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
    assert (out["forward"]["episodes"] == out["all"]["episodes"]) is forward
    assert (out["backward_at_some_time"]["episodes"] == out["all"]["episodes"]) is backward
