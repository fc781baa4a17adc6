"""The bench's cases: an env case (env.step() against raw physics), a training case (one stage's `learn()` under the
training probe) and the runners and stage-1 checkpoint they are built from."""

from __future__ import annotations

import gc
import time
from pathlib import Path
from typing import Any

import torch

from mbc_rl.bench.timing import MemoryProbe
from mbc_rl.bench.training_probe import TrainingProbe



def env_case(task: str, stage: int, num_envs: int, device: torch.device, steps: int, overrides: dict) -> dict:
    import envs
    from envs.bench import env_rate, raw_physics_rate

    memory = MemoryProbe(device)
    memory.start()
    start = time.perf_counter()
    env = envs.make_env(task, num_envs=num_envs, device=str(device), stage=stage, **overrides)
    build_s = time.perf_counter() - start
    env_sps = env_rate(env, steps)
    physics_sps = raw_physics_rate(env, steps)
    decimation = env.cfg.sim.decimation
    row = {"task": task, "stage": stage, "num_envs": num_envs, "env_steps_per_s": round(env_sps, 1),
           "physics_steps_per_s": round(physics_sps, 1),
           "physics_limit_env_steps_per_s": round(physics_sps / decimation, 1),
           "env_over_physics_limit": round(env_sps / (physics_sps / decimation), 4), "decimation": decimation,
           "steps_timed": steps, "build_s": round(build_s, 2), **memory.read()}
    del env
    gc.collect()
    return row


def _train_dict(stage: int, steps_per_env: int | None, train_set: dict | None = None) -> tuple[Any, dict]:
    import envs
    from configs.overrides import apply_overrides

    cfg = apply_overrides(envs.get_task("go2_mbc").train_cfg(stage=stage), train_set)
    train = cfg.to_rsl_rl_dict(run_name="bench")
    if steps_per_env is not None:
        train["num_steps_per_env"] = steps_per_env
    return cfg, train


def _make_runner(stage: int, num_envs: int, device: torch.device, overrides: dict, log_dir: Path,
                 steps_per_env: int | None, stage1_checkpoint: Path | None, train_set: dict | None = None):
    import envs
    from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
    from mbc_rl.runners.roa_runner import RoaRunner

    cfg, train = _train_dict(stage, steps_per_env, train_set)
    torch.manual_seed(cfg.seed)
    env_overrides = {"seed": cfg.seed, **overrides}  # the stage's env as train.py builds it: the task's config
    env = envs.make_env("go2_mbc", num_envs=num_envs, device=str(device), stage=stage, **env_overrides)
    if stage == 1:
        return RoaRunner(env, train, log_dir=str(log_dir), device=str(device))
    return MultiAgentRunner(env, train, log_dir=str(log_dir), device=str(device), stage1_checkpoint=stage1_checkpoint)


def _close_writer(runner) -> None:
    writer = getattr(runner.logger, "writer", None)
    if writer is not None and hasattr(writer, "close"):
        writer.close()  # its flush thread must stop before the temporary log dir goes


def train_case(stage: int, num_envs: int, device: torch.device, overrides: dict, log_dir: Path, warmup: int,
               iterations: int, profile_iterations: int, audit: bool, steps_per_env: int | None,
               stage1_checkpoint: Path | None = None, train_set: dict | None = None) -> tuple[dict, Path | None]:
    """One stage's `learn()` under the probe; returns its row and its newest checkpoint (the stage-2 hand-off)."""
    from mbc_rl.checkpoint import checkpoints_in

    memory = MemoryProbe(device)
    memory.start()
    start = time.perf_counter()
    runner = _make_runner(stage, num_envs, device, overrides, log_dir, steps_per_env, stage1_checkpoint, train_set)
    build_s = time.perf_counter() - start
    probe = TrainingProbe(runner, device, warmup, iterations, profile_iterations, audit)
    probe.install()
    try:
        runner.learn(probe.num_iterations, init_at_random_ep_len=True)
    finally:
        probe.remove()
        _close_writer(runner)
    steps = runner.cfg["num_steps_per_env"] * runner.env.num_envs
    row = {"stage": stage, "task": "go2_mbc", "num_envs": num_envs, "num_steps_per_env": runner.cfg["num_steps_per_env"],
           "steps_per_iteration": steps, "warmup_iterations": warmup, "timed_iterations": iterations,
           "profiled_iterations": profile_iterations, "build_s": round(build_s, 2),
           **probe.summary(steps), **memory.read()}
    found = checkpoints_in(log_dir)
    del runner, probe
    gc.collect()
    return row, (found[-1][1] if found else None)


def make_stage1_checkpoint(num_envs: int, device: torch.device, overrides: dict, log_dir: Path,
                           steps_per_env: int | None) -> Path:
    """One stage-1 iteration in `log_dir`: the stage-1 checkpoint (weights, VAE, tau) stage 2 starts from."""
    from mbc_rl.checkpoint import checkpoints_in

    runner = _make_runner(1, num_envs, device, overrides, log_dir, steps_per_env, None)
    try:
        runner.learn(1)
    finally:
        _close_writer(runner)
    del runner
    gc.collect()
    return checkpoints_in(log_dir)[-1][1]
