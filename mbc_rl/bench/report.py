"""The report: run metadata (card, commit, versions), the targets a run is judged against, and the Markdown tables
printed after the JSON."""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import shlex
import subprocess
from typing import Any

import torch
import warp as wp

from mbc_rl.bench.paths import REPO
from mbc_rl.card import card_name

TARGET_ENV_RATIO = 0.75
TARGET_STAGE2_STEPS = 150_000.0
TARGET_MEMORY_GB = 20.0


def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def metadata(device: torch.device, argv: list[str], quick: bool) -> dict:
    card = card_name(device)
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "card": card, "device": str(device), "quick": quick,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": _git("rev-parse", "HEAD"), "git_dirty": None if status is None else bool(status),
        "command": "python -m mbc_rl.bench " + shlex.join(argv),
        "host": platform.node(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__, "warp": wp.__version__,
                     "mujoco_warp": _version("mujoco-warp"), "mujoco": _version("mujoco"),
                     "rsl_rl": _version("rsl-rl-lib"), "cuda": torch.version.cuda},
    }


def targets(result: dict, device: torch.device) -> list[dict]:
    """The issue's targets; `pass` is None where a target does not apply to this run (device, card or size)."""
    out = []
    for row in result["env"]:
        if row["task"] == "go2_mbc":
            out.append({"name": f"go2_mbc env steps/s >= {TARGET_ENV_RATIO} x physics/decimation ({row['num_envs']} envs)",
                        "value": row["env_over_physics_limit"], "pass": row["env_over_physics_limit"] >= TARGET_ENV_RATIO})
    stage2 = result["train"].get("stage2")
    if stage2 is not None and "train_steps_per_s" in stage2:
        applies = device.type == "cuda" and "H100" in result["meta"]["card"] and stage2["num_envs"] == 4096
        value = stage2["train_steps_per_s"]
        out.append({"name": "stage-2 training >= 150k env steps/s at 4096 envs on H100", "value": value,
                    "pass": (value >= TARGET_STAGE2_STEPS) if applies else None})
    peaks = [r["peak_gpu_memory_gb"] for r in [*result["env"], *result["train"].values()]
             if r.get("peak_gpu_memory_gb") is not None]
    out.append({"name": f"peak GPU memory <= {TARGET_MEMORY_GB:g} GB (largest case)", "value": max(peaks) if peaks else None,
                "pass": (max(peaks) <= TARGET_MEMORY_GB) if peaks else None})
    return out


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.3g}"
    return str(value)


def markdown(result: dict) -> str:
    meta = result["meta"]
    lines = [f"### mbc bench: {meta['card']} ({meta['device']}), {meta['date']}, commit {(meta['git_commit'] or '?')[:10]}"
             f"{' (dirty)' if meta['git_dirty'] else ''}", "", f"`{meta['command']}`", ""]
    if result["env"]:
        lines += ["| task | envs | env steps/s | physics steps/s | physics / decimation | env / limit | peak GB |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for r in result["env"]:
            lines.append(f"| {r['task']} (stage {r['stage']}) | {r['num_envs']} | {_fmt(r['env_steps_per_s'])} | "
                         f"{_fmt(r['physics_steps_per_s'])} | {_fmt(r['physics_limit_env_steps_per_s'])} | "
                         f"{_fmt(r['env_over_physics_limit'])} | {_fmt(r['peak_gpu_memory_gb'])} |")
        lines.append("")
    if result["train"]:
        lines += ["| training | envs | train steps/s | collection steps/s | sim | act | learn | other | peak GB |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, r in result["train"].items():
            c = r.get("split_coarse", {})
            lines.append(f"| {name} | {r['num_envs']} | {_fmt(r.get('train_steps_per_s'))} | "
                         f"{_fmt(r.get('collection_steps_per_s'))} | {_fmt(c.get('simulation'))} | "
                         f"{_fmt(c.get('inference'))} | {_fmt(c.get('learning'))} | {_fmt(c.get('other'))} | "
                         f"{_fmt(r.get('peak_gpu_memory_gb'))} |")
        lines.append("")
        for name, r in result["train"].items():
            sites = [s for s in r.get("hot_path", {}).get("sync_sites", []) if s["phase"] == "collection"]
            if sites:
                lines += [f"{name}: host syncs per env step (CUDA semantics)", "", "| per step | category | op | site |",
                          "|---:|---|---|---|"]
                lines += [f"| {s['count']:g} | {s['category']} | {s['op']} | {s['site']} |" for s in sites]
                lines.append("")
            op_sites = r.get("hot_path", {}).get("op_sites", [])
            if op_sites:
                lines += [f"{name}: where the torch ops come from (collection: per env step, learning: per iteration)",
                          "", "| phase | torch ops | site |", "|---|---:|---|"]
                lines += [f"| {s['phase']} | {s['torch_ops']:g} | {s['site']} |" for s in op_sites]
                lines.append("")
    lines += ["| target | value | pass |", "|---|---:|---|"]
    lines += [f"| {t['name']} | {_fmt(t['value'])} | {_fmt(t['pass'])} |" for t in result["targets"]]
    return "\n".join(lines)
