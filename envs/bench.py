"""Env speed against the simulator's own limit, in one process: prints JSON.

    python -m envs.bench --task go2_flat --num-envs 4096 --device cuda
    python -m envs.bench --task go2_mbc --stage 2 --num-envs 4096 --device cuda

`physics_steps_per_s` is raw `mujoco_warp.step` on the env's own model and data (same terrain,
same world count), graph-captured on CUDA; `env_steps_per_s` is `env.step()` with everything on
(PD, delay, rewards, height map, noise, randomization, resets). The ratio the issue asks for is
env_steps_per_s / (physics_steps_per_s / decimation).
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco_warp as mjw
import torch
import warp as wp

import envs
from mbc_rl.card import card_name
from configs.overrides import parse_set_args


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def raw_physics_rate(env, steps: int) -> float:
    """Physics steps per second of plain `mujoco_warp.step` on the env's model and data."""
    sim = env.sim
    with wp.ScopedDevice(sim.wp_device):
        mjw.step(sim.model, sim.data)
        graph = None
        if sim.wp_device.is_cuda:
            wp.synchronize_device(sim.wp_device)
            with wp.ScopedCapture(device=sim.wp_device) as capture:
                for _ in range(sim.cfg.decimation):
                    mjw.step(sim.model, sim.data)
            graph = capture.graph
        wp.synchronize_device(sim.wp_device)
        start = time.perf_counter()
        for _ in range(steps):
            if graph is not None:
                wp.capture_launch(graph)
            else:
                for _ in range(sim.cfg.decimation):
                    mjw.step(sim.model, sim.data)
        wp.synchronize_device(sim.wp_device)
        elapsed = time.perf_counter() - start
    return steps * sim.cfg.decimation * env.num_envs / elapsed


def env_rate(env, steps: int, action_std: float = 0.3) -> float:
    """Env (policy) steps per second with random actions."""
    actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    for _ in range(3):
        env.step(actions.normal_(0.0, action_std))
    _sync(env.device)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions.normal_(0.0, action_std))
    _sync(env.device)
    return steps * env.num_envs / (time.perf_counter() - start)


def peak_memory_gb(device: torch.device) -> float | None:
    if device.type != "cuda":
        return None
    return torch.cuda.max_memory_allocated(device) / 1e9


def run(task: str, num_envs: int, device: str, stage: int, steps: int, overrides: dict) -> dict:
    t0 = time.perf_counter()
    env = envs.make_env(task, num_envs=num_envs, device=device, stage=stage, **overrides)
    build_s = time.perf_counter() - t0
    dev = env.device
    env_sps = env_rate(env, steps)
    physics_sps = raw_physics_rate(env, steps)
    ratio = env_sps / (physics_sps / env.cfg.sim.decimation)
    out = {
        "task": task, "stage": stage, "num_envs": num_envs, "device": str(dev),
        "card": card_name(dev),
        "env_steps_per_s": round(env_sps, 1), "physics_steps_per_s": round(physics_sps, 1),
        "physics_limit_env_steps_per_s": round(physics_sps / env.cfg.sim.decimation, 1),
        "env_over_physics_limit": round(ratio, 3), "build_and_compile_s": round(build_s, 1),
        "peak_gpu_memory_gb": peak_memory_gb(dev), "steps_timed": steps,
    }
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="go2_flat", choices=envs.list_tasks())
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--set", nargs="*", default=[], help="config overrides, e.g. terrain.num_rows=4")
    args = p.parse_args(argv)
    overrides = parse_set_args(args.set)
    for n in args.num_envs:
        print(json.dumps(run(args.task, n, args.device, args.stage, args.steps, overrides)), flush=True)


if __name__ == "__main__":
    main()
