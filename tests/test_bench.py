"""The benchmark (mbc_rl/bench/): `--quick` on the CPU runs end to end and reports every field with sane values,
leaves no files behind, and the host-sync audit flags exactly the ops that make a CUDA host wait."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mbc_rl.bench import COARSE, SPLIT_ORDER, SyncAudit, Timed

REPO = Path(__file__).resolve().parents[1]
TASKS = ("go2_flat", "go2_mbc")
QUICK_ENVS = (16, 32)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One `--quick` run from the repo root (the env reads its MJCF by a repo-relative path) with its own TMPDIR."""
    work = tmp_path_factory.mktemp("bench")
    tmp = work / "tmp"
    tmp.mkdir()
    out = work / "results.json"
    before = sorted(p.name for p in REPO.iterdir())
    proc = subprocess.run([sys.executable, "-m", "mbc_rl.bench", "--quick", "--device", "cpu", "--out", str(out)],
                          cwd=REPO, env={**os.environ, "TMPDIR": str(tmp)}, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-6000:]
    return {"result": json.loads(out.read_text()), "stdout": proc.stdout, "work": work, "tmp": tmp,
            "repo_before": before, "repo_after": sorted(p.name for p in REPO.iterdir())}


def test_stdout_is_the_json_then_markdown_tables(quick):
    obj, end = json.JSONDecoder().raw_decode(quick["stdout"])
    assert obj == quick["result"]
    tables = quick["stdout"][end:]
    assert "| task | envs | env steps/s |" in tables and "| training | envs | train steps/s |" in tables
    assert "| target | value | pass |" in tables


def test_metadata(quick):
    meta = quick["result"]["meta"]
    for key in ("card", "device", "date", "git_commit", "git_dirty", "command", "versions", "wall_s", "torch_threads"):
        assert key in meta, key
    assert meta["device"] == "cpu" and meta["quick"] is True and meta["card"]
    assert meta["command"].startswith("python -m mbc_rl.bench --quick --device cpu")
    assert meta["git_commit"] is None or len(meta["git_commit"]) == 40
    assert meta["torch_threads"] == 1 and meta["wall_s"] > 0


def test_env_rows_have_positive_rates_and_no_gpu_memory(quick):
    rows = quick["result"]["env"]
    assert [(r["task"], r["num_envs"]) for r in rows] == [(t, n) for t in TASKS for n in QUICK_ENVS]
    for r in rows:
        assert r["stage"] == (2 if r["task"] == "go2_mbc" else 1)
        for key in ("env_steps_per_s", "physics_steps_per_s", "physics_limit_env_steps_per_s", "env_over_physics_limit"):
            assert math.isfinite(r[key]) and r[key] > 0, (key, r)
        assert r["physics_limit_env_steps_per_s"] == pytest.approx(r["physics_steps_per_s"] / r["decimation"], rel=1e-3)
        assert r["env_over_physics_limit"] == pytest.approx(r["env_steps_per_s"] / r["physics_limit_env_steps_per_s"],
                                                            rel=1e-2)
        assert r["peak_gpu_memory_gb"] is None and r["torch_peak_gb"] is None


@pytest.mark.parametrize("stage", [1, 2])
def test_training_rows_rates_and_time_split(quick, stage):
    r = quick["result"]["train"][f"stage{stage}"]
    assert r["stage"] == stage and r["num_envs"] == 16 and r["steps_per_iteration"] == 16 * r["num_steps_per_env"]
    assert r["timed_iterations"] >= 1 and r["profiled_iterations"] >= 1
    for key in ("train_steps_per_s", "collection_steps_per_s", "profiled_train_steps_per_s", "iteration_s"):
        assert math.isfinite(r[key]) and r[key] > 0, key
    assert r["collection_steps_per_s"] >= r["train_steps_per_s"]  # collection is part of the iteration
    assert 0 < r["collection_fraction"] <= 1
    split, coarse = r["split"], r["split_coarse"]
    assert set(split) <= set(SPLIT_ORDER) and {"env_step", "act", "storage", "update", "other"} <= set(split)
    assert ("gate" in split) == (stage == 2) and ("vae_update" in split) == (stage == 1)
    assert all(0.0 <= v <= 1.0 for v in split.values())
    assert sum(split.values()) == pytest.approx(1.0, abs=2e-3)
    assert set(coarse) == set(COARSE) and sum(coarse.values()) == pytest.approx(1.0, abs=2e-3)
    assert split["env_step"] > 0 and split["act"] > 0 and split["update"] > 0
    assert r["peak_gpu_memory_gb"] is None


@pytest.mark.parametrize("stage", [1, 2])
def test_hot_path_audit(quick, stage):
    hot = quick["result"]["train"][f"stage{stage}"]["hot_path"]
    per_step = hot["per_env_step"]
    assert per_step["env_step"]["torch_ops"] > 0 and per_step["act"]["torch_ops"] > 0
    assert hot["per_iteration_learning"]["update"]["torch_ops"] > 0
    assert hot["host_costs"]["torch_op_host_us"] > 0 and hot["host_costs"]["reset_data_host_ms"] > 0
    assert hot["sync_sites"], "rsl-rl's logger reads done envs to the host every step"
    for site in hot["sync_sites"]:
        assert site["phase"] in ("collection", "learning") and site["count"] > 0
        assert site["category"] in (*SPLIT_ORDER, "runner") and ":" in site["site"] and site["op"] and site["kind"]
    counted = sum(s["count"] for s in hot["sync_sites"] if s["phase"] == "collection")
    assert counted == pytest.approx(sum(c["host_syncs"] for c in per_step.values()), abs=0.05)
    for phase, per_phase in (("collection", per_step), ("learning", hot["per_iteration_learning"])):
        sites = [s for s in hot["op_sites"] if s["phase"] == phase]
        assert 0 < len(sites) <= 12 and all(s["torch_ops"] > 0 and " (" in s["site"] for s in sites)
        assert [s["torch_ops"] for s in sites] == sorted((s["torch_ops"] for s in sites), reverse=True)
        assert sum(s["torch_ops"] for s in sites) <= sum(c["torch_ops"] for c in per_phase.values()) + 0.05
    collection = {s["site"].split(" (")[0] for s in hot["op_sites"] if s["phase"] == "collection"}
    assert any(site.startswith("envs/") for site in collection), collection  # the env's own code, by file


def test_targets(quick):
    targets = {t["name"]: t for t in quick["result"]["targets"]}
    ratio = [t for name, t in targets.items() if name.startswith("go2_mbc env steps/s")]
    assert len(ratio) == len(QUICK_ENVS) and all(isinstance(t["pass"], bool) for t in ratio)
    stage2 = next(t for name, t in targets.items() if name.startswith("stage-2 training"))
    memory = next(t for name, t in targets.items() if name.startswith("peak GPU memory"))
    assert stage2["pass"] is None and stage2["value"] > 0  # an H100 target: not judged on a CPU run
    assert memory["pass"] is None and memory["value"] is None


def test_no_files_left_behind(quick):
    left = [p.name for p in quick["tmp"].iterdir() if not p.name.startswith("torchinductor_")]  # torch's own cache
    assert left == []  # the temporary stage-1/2 log dirs are gone
    assert sorted(p.name for p in quick["work"].iterdir()) == ["results.json", "tmp"]
    assert quick["repo_after"] == quick["repo_before"]  # no logs/ or other output in the working tree


# --- the pieces, without an env ----------------------------------------------------------------------------------
def test_sync_audit_flags_what_makes_a_cuda_host_wait():
    x, index = torch.rand(8), torch.tensor([1, 2])
    lin = torch.nn.Linear(8, 1)
    opt = torch.optim.Adam(lin.parameters())
    audit = SyncAudit(torch.device("cpu"))
    waits = {"item": lambda: x.sum().item(), "bool": lambda: bool((x > 2).any()), "nonzero": lambda: (x > 0.5).nonzero(),
             "mask": lambda: x[x > 0.5], "list index": lambda: x[[0, 3]], "tensor": lambda: torch.tensor([1.0]) * x[:1],
             "cpu": lambda: x.cpu(), "tolist": lambda: x.tolist(), "unique": lambda: torch.unique(x)}
    with audit:
        for name, fn in waits.items():
            audit.categories[:] = [name]
            fn()
        audit.categories[:] = ["free"]
        x[index] = 0.0  # the 0 is a device scalar on CUDA: no copy
        _ = x * 2 + torch.where(x > 0.5, x, 0.0)
        lin(x).sum().backward()
        opt.step()  # Adam's step counters live on the CPU
    assert torch.Tensor.cpu is torch._C.TensorBase.cpu  # the audit put the methods back
    report = audit.report(steps=1)
    counts = {s["category"]: 0 for s in report["sync_sites"]}
    for s in report["sync_sites"]:
        counts[s["category"]] += s["count"]
    assert counts == {name: 1.0 for name in waits}, counts
    assert report["per_env_step"]["free"]["torch_ops"] > 0 and report["per_env_step"]["free"]["host_syncs"] == 0


def test_timed_proxy_is_transparent():
    class Thing:
        def __init__(self):
            self.value = 1

        def work(self, a, b=0):
            return a + b + self.value

        def __call__(self, a):
            return 10 * a

    calls = []
    thing = Thing()
    proxy = Timed(thing, {"work": lambda fn, *a, **k: calls.append("work") or fn(*a, **k),
                          "__call__": lambda fn, *a, **k: calls.append("call") or fn(*a, **k)})
    assert proxy.work(2, b=3) == 6 and proxy(4) == 40 and calls == ["work", "call"]
    proxy.value = 5  # assignments reach the wrapped object
    assert thing.value == 5 and proxy.value == 5 and isinstance(proxy, Thing)


def test_train_set_reaches_the_training_config():
    from mbc_rl.bench import _train_dict

    _, train = _train_dict(2, None, {"percep_policy.max_std": "0.3", "runner.cuda_graph_update": "true"})
    assert train["percep"]["actor"]["distribution_cfg"]["std_range"] == [0.0, 0.3]
    assert train["cuda_graph_update"] is True
    with pytest.raises(KeyError, match="percep_policy"):
        _train_dict(1, None, {"percep_policy.max_std": "0.3"})  # a stage-2 field on stage 1: named, not ignored
