"""The command line: the full and `--quick` sizes, argument parsing, and one run of every case into one JSON object
printed with its Markdown tables."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

import mbc_rl.bench
from mbc_rl.bench.cases import env_case, make_stage1_checkpoint, train_case
from mbc_rl.bench.report import markdown, metadata, targets

QUICK_TERRAIN = {"terrain.num_rows": 2, "terrain.num_cols": 4, "terrain.tile_size": 4.0, "terrain.border_size": 2.0,
                 "terrain.platform_size": 1.5}
# 2 warm-up iterations: iteration 0 is a history-encoder iteration, so the CUDA graph of the blind PPO step is
# captured in iteration 1 and the timed iterations replay it
FULL = {"num_envs": [1024, 4096, 8192], "env_steps": 200, "train_envs": 4096, "warmup_iterations": 2,
        "iterations": 5, "profile_iterations": 3, "steps_per_env": None, "threads": None}
QUICK = {"num_envs": [16, 32], "env_steps": 5, "train_envs": 16, "warmup_iterations": 1, "iterations": 1,
         "profile_iterations": 1, "steps_per_env": 8, "threads": 1}


def log(message: str) -> None:
    print(f"[bench] {message}", file=sys.stderr, flush=True)


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mbc_rl.bench", description=mbc_rl.bench.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="CI size: 16/32 envs, small terrain, 8-step rollouts, 1+1+1+1 iterations, one torch thread")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--num-envs", type=int, nargs="+", default=None, help="env-case world counts (default 1024 4096 8192)")
    p.add_argument("--tasks", nargs="*", default=["go2_flat", "go2_mbc"], help="env cases; none: skip them")
    p.add_argument("--env-steps", type=int, default=None, help="timed env / physics steps per env case (default 200)")
    p.add_argument("--train-stages", type=int, nargs="*", default=[1, 2], choices=[1, 2], help="none: skip training")
    p.add_argument("--train-envs", type=int, default=None, help="envs of the training cases (default 4096)")
    p.add_argument("--warmup-iterations", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="timed training iterations (default 5)")
    p.add_argument("--profile-iterations", type=int, default=None, help="iterations with a sync per call (default 3)")
    p.add_argument("--steps-per-env", type=int, default=None, help="rollout length (default: the config's 21)")
    p.add_argument("--no-audit", action="store_true", help="skip the host-sync audit iteration")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: torch's; --quick: 1, small CPU ops are faster unthreaded)")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override for every case, e.g. --set terrain.num_rows=4 (repeatable)")
    p.add_argument("--train-set", dest="train_set", action="append", default=[], metavar="KEY=VALUE",
                   help="training config override for each training case (not the stage-1 hand-off), "
                        "e.g. --train-set runner.cuda_graph_update=true (repeatable)")
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.iterations < 1:
        p.error("--iterations must be >= 1 (the throughput comes from the timed iterations)")
    if args.warmup_iterations < 1:
        p.error("--warmup-iterations must be >= 1 (the first iteration captures graphs and compiles kernels)")
    return args


def run(args: argparse.Namespace, argv: list[str]) -> dict:
    importlib.import_module("envs")  # registers the tasks; a bare `import envs` would read as unused
    from configs.overrides import parse_set_args

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", torch.cuda.current_device())
    overrides = {**(QUICK_TERRAIN if args.quick else {}), **parse_set_args(args.env_set)}
    train_set = parse_set_args(args.train_set)
    started = time.perf_counter()
    result: dict[str, Any] = {"meta": metadata(device, argv, args.quick),
                              "config": {"num_envs": args.num_envs, "tasks": args.tasks, "env_steps": args.env_steps,
                                         "train_stages": args.train_stages, "train_envs": args.train_envs,
                                         "warmup_iterations": args.warmup_iterations, "iterations": args.iterations,
                                         "profile_iterations": args.profile_iterations,
                                         "steps_per_env": args.steps_per_env, "audit": not args.no_audit,
                                         "train_overrides": train_set,
                                         "env_overrides": overrides},
                              "env": [], "train": {}}
    for task in args.tasks:
        stage = 2 if task == "go2_mbc" else 1  # the task config sets the stage-2 height-map noise
        for n in args.num_envs:
            log(f"env case {task} stage {stage}, {n} envs on {device}")
            result["env"].append(env_case(task, stage, n, device, args.env_steps, overrides))
    with tempfile.TemporaryDirectory(prefix="mbc_bench_") as tmp:
        stage1_checkpoint = None
        for stage in sorted(args.train_stages):
            if stage == 2 and stage1_checkpoint is None:
                log("stage 2 needs a stage-1 checkpoint: one stage-1 iteration in a temporary log dir")
                stage1_checkpoint = make_stage1_checkpoint(min(args.train_envs, 256), device, overrides,
                                                           Path(tmp) / "stage1_handoff", args.steps_per_env)
            log(f"training case stage {stage}, {args.train_envs} envs on {device}")
            row, checkpoint = train_case(stage, args.train_envs, device, overrides, Path(tmp) / f"stage{stage}",
                                         args.warmup_iterations, args.iterations, args.profile_iterations,
                                         not args.no_audit, args.steps_per_env, stage1_checkpoint, train_set)
            result["train"][f"stage{stage}"] = row
            if stage == 1:
                stage1_checkpoint = checkpoint
    result["targets"] = targets(result, device)
    result["meta"]["wall_s"] = round(time.perf_counter() - started, 1)
    return result


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    with contextlib.redirect_stdout(sys.stderr):  # library prints (rsl-rl, the runners) stay off the JSON
        result = run(args, argv)
    text = json.dumps(result, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    print()
    print(markdown(result), flush=True)
    return result
