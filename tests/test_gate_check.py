"""scripts/gate_check.py: the shipped VAE's familiarity test per terrain type, clean and noisy maps."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.gate_check import gate_check  # noqa: E402

STAGE2 = "resources/policies/go2_mbc/stage2.pt"
SHIPPED_TAU = json.loads(Path("resources/policies/go2_mbc/manifest.json").read_text())["stage2"]["tau"]


def test_gate_check_reads_every_type_and_tells_gaps_from_stairs(one_thread, tmp_path):
    state = torch.load(STAGE2, map_location="cpu", weights_only=False)
    assert 0.15 < state["edge_tau"] < 0.3  # the shipped file carries the edge threshold it trained with
    state["edge_tau"] = None  # as a stage-2 file from before the edge test
    before_edge_test = tmp_path / "stage2.pt"
    torch.save(state, before_edge_test)
    out = gate_check(str(before_edge_test), maps=64)
    assert out["tau"] == pytest.approx(SHIPPED_TAU, abs=1e-6)
    types = out["types"]
    assert set(types) >= {"stairs_up", "gap", "pillars"} and types["stairs_up"]["stage1_type"]
    for name in ("clean", "noisy"):
        assert types["stairs_up"][name]["familiar"] >= 0.9  # the VAE trained on stairs: familiar
        assert types["gap"][name]["familiar"] <= 0.5  # a 1 m deep gap in view is not
    assert types["flat"]["clean"]["E_median"] < types["flat"]["noisy"]["E_median"]  # noise alone raises E
    # a file from before the edge test: its threshold is measured here, on the stage-1 types' maps
    assert out["edge_tau_source"].startswith("measured") and 0.15 < out["edge_tau"] < 0.3
    for name, row in types.items():
        assert row["noisy"]["familiar_edge"] <= row["noisy"]["familiar"]  # both tests: never more familiar
        if row["stage1_type"]:
            assert row["noisy"]["familiar_edge"] == 1.0  # the threshold's own maps (and their like) pass
    assert types["pit"]["noisy"]["familiar_edge"] < types["pit"]["noisy"]["familiar"] - 0.1


def test_gate_rollout_reads_the_runners_rates_and_the_edge_test_only_lowers_them(one_thread):
    from scripts.gate_rollout import gate_rollout

    args = dict(checkpoint=STAGE2, num_envs=8, rollouts=1, device="cpu", env_set=[])
    paper = gate_rollout(**args, edge_tau=None, edge_test=False)
    strict = gate_rollout(**args, edge_tau=0.01, edge_test=True)  # any edge taller than 1 cm is new
    assert paper["edge_tau"] is None and strict["edge_tau"] == 0.01 and paper["tau"] == pytest.approx(SHIPPED_TAU, abs=1e-6)
    assert paper["rate_by_type"].keys() == strict["rate_by_type"].keys() and len(paper["rate_by_type"]) >= 2
    assert sum(paper["share_by_type"].values()) == pytest.approx(1.0)
    for t, rate in paper["rate_by_type"].items():
        assert 0.0 <= strict["rate_by_type"][t] <= rate <= 1.0  # the same rollout (seeded): one more condition
    assert strict["rate"] < paper["rate"]


def test_gate_study_runs_small_and_its_edge_statistic_is_the_gates(one_thread, tmp_path):
    import json
    import subprocess

    out = tmp_path / "study.json"
    subprocess.run([sys.executable, "scripts/gate_study.py", "--train-maps", "2000", "--holdout-maps", "500",
                    "--eval-maps", "100", "--epochs", "2", "--batch", "512", "--out", str(out)],
                   check=True, capture_output=True, cwd=Path(__file__).resolve().parents[1])
    res = json.loads(out.read_text())
    assert set(res["tau"]) >= {"a", "b", "c", "d", "e"} and 0.1 < res["tau"]["e"]["max"] < 0.3  # metres
    types = res["types"]
    assert types["stairs_up"]["all"]["e"]["familiar"] >= 0.9  # a stage-1 type under its own threshold
    # the edge statistic needs no VAE: even with 2-epoch VAEs it flags pits that E alone reads familiar
    assert types["pit"]["all"]["e"]["familiar"] < types["pit"]["all"]["a"]["familiar"] - 0.2
