"""The GPU-call scripts parse, and scripts/device_ab.sh refuses what the device cannot return (no training here:
their CPU dry runs are in their headers)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script", ["scripts/device_train.sh", "scripts/device_ab.sh"])
def test_script_parses(script):
    assert subprocess.run(["bash", "-n", script], cwd=REPO).returncode == 0


def ab(tmp_path, **env) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "scripts/device_ab.sh"], cwd=REPO, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "OUT": str(tmp_path / "out"), "LOG_DIR": str(tmp_path / "runs"), **env})


def test_ab_needs_both_settings(tmp_path):
    result = ab(tmp_path, AB_A="seed=1")
    assert result.returncode != 0 and "AB_B" in result.stderr
    assert not (tmp_path / "runs").exists()  # nothing copied, nothing started


def test_ab_trains_one_stage_per_call(tmp_path):
    result = ab(tmp_path, AB_A="seed=1", AB_B="seed=2", S1="60", S2="60")
    assert result.returncode == 2 and "one stage per call" in result.stderr
    assert not (tmp_path / "runs").exists()
