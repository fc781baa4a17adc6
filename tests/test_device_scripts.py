"""The GPU-call scripts parse, and scripts/device_ab.sh refuses what the device cannot return (no training here:
their CPU dry runs are in their headers)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# the scripts call `python`, as on the device: this interpreter (a CI shell has no venv on its PATH)
SCRIPT_ENV = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


@pytest.mark.parametrize("script", ["scripts/device_train.sh", "scripts/device_ab.sh"])
def test_script_parses(script):
    assert subprocess.run(["bash", "-n", script], cwd=REPO).returncode == 0


def ab(tmp_path, **env) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "scripts/device_ab.sh"], cwd=REPO, capture_output=True, text=True, timeout=60,
                          env={**SCRIPT_ENV, "OUT": str(tmp_path / "out"), "LOG_DIR": str(tmp_path / "runs"), **env})


def test_ab_needs_both_settings(tmp_path):
    result = ab(tmp_path, AB_A="seed=1")
    assert result.returncode != 0 and "AB_B" in result.stderr
    assert not (tmp_path / "runs").exists()  # nothing copied, nothing started


def test_ab_trains_one_stage_per_call(tmp_path):
    result = ab(tmp_path, AB_A="seed=1", AB_B="seed=2", S1="60", S2="60")
    assert result.returncode == 2 and "one stage per run" in result.stderr
    assert not (tmp_path / "runs").exists()


def test_ab_runs_may_train_different_stages_but_not_both(tmp_path):
    both = ab(tmp_path, AB_A="seed=1", AB_B="seed=2", S1="60", VARS_B="S2=60")
    assert both.returncode == 2 and "run b has both" in both.stderr
    bad = ab(tmp_path, AB_A="seed=1", AB_B="seed=2", VARS_A="s2")
    assert bad.returncode == 2 and "VARS_A" in bad.stderr and "NAME=VALUE" in bad.stderr
    assert not (tmp_path / "runs").exists()


def test_ab_needs_a_third_run_before_a_fourth(tmp_path):
    result = ab(tmp_path, AB_A="seed=1", AB_B="seed=2", AB_D="seed=4")
    assert result.returncode == 2 and "AB_C" in result.stderr
    assert not (tmp_path / "runs").exists()
    own = ab(tmp_path, DEVICE="cpu", AB_A="seed=1", AB_B="seed=2", VARS_A="NUM_ENVS=8")  # trains nothing (S1 = S2 = 0)
    assert own.returncode == 0, own.stderr
    assert "[a] device_train.sh: METHOD=mbc S1=0 S2=0 NUM_ENVS=8 " in own.stdout
    assert "[b] device_train.sh: METHOD=mbc S1=0 S2=0 NUM_ENVS=4096 " in own.stdout


@pytest.mark.parametrize("runs", [2, 4])
def test_ab_gives_each_run_its_settings_and_keeps_the_return_to_eight_files(tmp_path, runs):
    # S1 = S2 = 0 trains nothing: what is left is the plumbing (settings per run, files per run)
    names = "abcd"[:runs]
    env = {f"AB_{v.upper()}": f"seed={k}" for k, v in enumerate(names)}
    result = ab(tmp_path, DEVICE="cpu", TRAIN_SET="runner.save_interval=5", TRAIN_C="algorithm.entropy_coef=0.005", **env)
    assert result.returncode == 0, result.stderr
    for k, v in enumerate(names):
        train_set = "runner.save_interval=5 algorithm.entropy_coef=0.005" if v == "c" else "runner.save_interval=5"
        settings = f"METHOD=mbc S1=0 S2=0 NUM_ENVS=4096 ENV_SET='seed={k}' TRAIN_SET='{train_set}'"
        assert f"[{v}] device_train.sh: {settings}" in result.stdout
    files = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*") if p.is_file())
    expected = {2: ["a/manifest.json", "a/results.tgz", "b/manifest.json", "b/results.tgz"],
                4: [f"{v}/results.tgz" for v in names]}[runs]
    assert files == expected  # 3-4 runs ship nothing (SHIP=0): checkpoint + results.tgz each, 8 files at most


def test_ab_runs_ship_into_their_own_trees_not_the_root(tmp_path):
    # two runs of one method would otherwise write (and return) the same resources/ file of the tree they came from
    result = ab(tmp_path, DEVICE="cpu", AB_A="seed=1", AB_B="seed=2")
    assert result.returncode == 0, result.stderr
    for v in "ab":
        own = tmp_path / "runs" / f"tree_{v}" / "resources" / "policies" / "go2_mbc" / "manifest.json"
        assert f"[{v}] device_train.sh: shipped beside {own}" in result.stdout


def test_ab_of_two_shipped_stage2_runs_returns_their_weights_not_their_resumable_parts(tmp_path):
    # what two shipped stage-2 runs leave: weights, 2 checkpoint parts named by the run's experiment (results.tgz
    # and manifest follow); an ablation's parts are go2_<method>.pt.part_*, not MBC's go2_mbc_stage2.pt.part_*
    for v, exp in (("a", "go2_mbc_stage2"), ("b", "go2_mbc_no_vae")):
        (tmp_path / "out" / v).mkdir(parents=True)
        for name in ("stage2.pt", f"{exp}.pt.part_aa", f"{exp}.pt.part_ab"):
            (tmp_path / "out" / v / name).write_bytes(b"x")
    result = ab(tmp_path, DEVICE="cpu", AB_A="seed=1", AB_B="seed=2")
    assert result.returncode == 0, result.stderr
    files = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert files == [f"{v}/{name}" for v in "ab" for name in ("manifest.json", "results.tgz", "stage2.pt")]


def test_ab_of_two_runs_with_ship_0_returns_their_resumable_parts(tmp_path):
    # SHIP=0: a run to be continued in a later session brings its checkpoint back (2 parts + results.tgz a run)
    parts = ("go2_mbc_stage2.pt.part_aa", "go2_mbc_stage2.pt.part_ab")
    for v in "ab":
        (tmp_path / "out" / v).mkdir(parents=True)
        for name in parts:
            (tmp_path / "out" / v / name).write_bytes(b"x")
    result = ab(tmp_path, DEVICE="cpu", AB_A="seed=1", AB_B="seed=2", SHIP="0")
    assert result.returncode == 0, result.stderr
    assert "SHIP=0" in result.stdout
    files = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert files == [f"{v}/{name}" for v in "ab" for name in (*parts, "results.tgz")]


def test_train_takes_one_stage2_start(tmp_path):
    result = subprocess.run(["bash", "scripts/device_train.sh"], cwd=REPO, capture_output=True, text=True, timeout=60,
                            env={**SCRIPT_ENV, "OUT": str(tmp_path / "out"), "LOG_DIR": str(tmp_path / "runs"),
                                 "STAGE1_CKPT": "a.pt", "INIT_WEIGHTS2": "b.pt", "S2": "60"})
    assert result.returncode == 2 and "set one" in result.stderr
    assert not (tmp_path / "runs" / "go2_mbc_stage2").exists()  # nothing trained


@pytest.mark.parametrize("method, stages, error", [("nope", {"S1": "60"}, "METHOD=nope is not a method"),
                                                    ("mbc_no_reg", {"S1": "60"}, "has no stage 1"),
                                                    ("baseline", {"S2": "60"}, "has no stage 2")])
def test_train_names_a_method_and_its_stages(tmp_path, method, stages, error):
    result = subprocess.run(["bash", "scripts/device_train.sh"], cwd=REPO, capture_output=True, text=True, timeout=120,
                            env={**SCRIPT_ENV, "OUT": str(tmp_path / "out"), "LOG_DIR": str(tmp_path / "runs"),
                                 "METHOD": method, **stages})
    assert result.returncode == 2 and error in result.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())  # nothing trained


def test_train_ships_no_stage_that_does_not_deploy(tmp_path):
    # RMA's phase 1 reads privileged observations: its checkpoint stays for phase 2, no stage1.pt ships
    from mbc_rl.methods import get_method

    exp1 = get_method("rma").train_cfg("go2_mbc", 1).runner.experiment_name
    run = tmp_path / "runs" / exp1 / "9999-12-31_23-59-59"  # sorts after the run the 1 s of training starts
    run.mkdir(parents=True)
    (run / "model_5.pt").write_bytes(b"x")
    result = subprocess.run(["bash", "scripts/device_train.sh"], cwd=REPO, capture_output=True, text=True, timeout=120,
                            env={**SCRIPT_ENV, "OUT": str(tmp_path / "out"), "LOG_DIR": str(tmp_path / "runs"),
                                 "METHOD": "rma", "S1": "1", "DEVICE": "cpu", "SNAPSHOT_S": "1"})
    assert result.returncode == 0, result.stderr
    assert "METHOD=rma stage 1 does not deploy: not shipped" in result.stdout
    assert not (tmp_path / "out" / "stage1.pt").exists() and (tmp_path / "out" / f"{exp1}.pt").exists()
