"""Pins the first two CPU training iterations of stage 1 and of stage 2 (fixed seed, the fake env) to the numbers
the code produced before the runner/PPO refactor (issue #28): losses, the rollouts' actions, tau and the weights.
Re-pinned once since, for an intended change: the stage-1 action penalty 0.1 -> 0 (stage 2 starts from stage 1).

A refactor that keeps behaviour keeps these numbers. To re-pin after an intended change of behaviour:
    OMP_NUM_THREADS=1 .venv/bin/python -m tests.test_pinned_training   # rewrites tests/data/pinned_training.json
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
from pathlib import Path

import pytest
import torch

from configs.terrain import TERRAIN_TYPES
from configs.train import stage1_blind, train_cfg

PINNED = Path(__file__).resolve().parent / "data" / "pinned_training.json"
REL, ABS = 1e-4, 1e-6  # same machine class, one thread: differences are float reassociation at most


def _stats(x: torch.Tensor) -> list[float]:
    x = x.detach().double()
    return [x.mean().item(), x.abs().mean().item(), x.pow(2).mean().sqrt().item()]


def _param_stats(module: torch.nn.Module) -> list[float]:
    flat = torch.cat([p.detach().double().flatten() for p in module.parameters()])
    return [flat.sum().item(), flat.abs().sum().item()]


class _Recorder:
    """Wraps what every runner calls: the env's step (applied actions), each agent's update (its rollout's
    actions, before the storage is cleared) and the logger (each iteration's losses)."""

    def __init__(self, runner, inner_env) -> None:
        self.out: dict[str, list] = {"applied": [], "losses": []}
        step = inner_env.step

        def recording_step(actions):
            self.out["applied"].append(actions.detach().clone())
            return step(actions)

        inner_env.step = recording_step
        agents = [("blind", runner.alg)] + ([("percep", runner.percep_alg)] if hasattr(runner, "percep_alg") else [])
        for name, alg in agents:
            self.out[f"{name}_actions"] = []
            self._wrap_update(alg, name)
        log = runner.logger.log

        def recording_log(**kwargs):
            self.out["losses"].append(dict(kwargs["loss_dict"]))
            return log(**kwargs)

        runner.logger.log = recording_log

    def _wrap_update(self, alg, name: str) -> None:
        update = alg.update

        def recording_update():
            self.out[f"{name}_actions"].append(_stats(alg.storage.actions))
            return update()

        alg.update = recording_update

    def numbers(self, steps_per_iteration: int) -> dict:
        applied = self.out.pop("applied")
        iterations = [torch.stack(applied[i:i + steps_per_iteration])
                      for i in range(0, len(applied), steps_per_iteration)]
        return {**self.out, "applied": [_stats(a) for a in iterations]}


def _quietly(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def stage1_numbers(log_dir: Path) -> dict:
    from mbc_rl.runners.roa_runner import RoaRunner
    from tests.fake_env import FakeLeggedEnv

    torch.manual_seed(0)
    cfg = stage1_blind()
    cfg.runner.save_interval = 2
    cfg.vae.mini_batch_size = 64
    env = FakeLeggedEnv(num_envs=8, seed=0)
    runner = _quietly(RoaRunner, env, cfg.to_rsl_rl_dict("pin"), log_dir=str(log_dir), device="cpu")
    recorder = _Recorder(runner, env)
    _quietly(runner.learn, 2)  # iteration 0: history encoder; iteration 1: PPO
    out = recorder.numbers(runner.cfg["num_steps_per_env"])
    out.update(tau=runner.vae_trainer.tau, actor=_param_stats(runner.alg.actor),
               critic=_param_stats(runner.alg.critic), vae=_param_stats(runner.vae))
    return out


def stage2_numbers(log_dir: Path, stage1: Path) -> dict:
    from types import SimpleNamespace

    import numpy as np

    from configs.overrides import apply_overrides
    from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
    from tests.fake_env import FakeLeggedEnv

    torch.manual_seed(0)
    cfg = train_cfg(stage=2)
    cfg.runner.save_interval = 2
    apply_overrides(cfg, {"percep_policy.zero_init_output": False})  # both agents act from the first step
    env = FakeLeggedEnv(num_envs=8, seed=0)
    types = ("slope", "stairs_up", "gap", "pillars")  # a 1 x 4 tile grid: per-terrain gate statistics
    env.terrain = SimpleNamespace(tile_type_ids=np.array([[TERRAIN_TYPES.index(t) for t in types]]))
    env.curriculum = SimpleNamespace(levels=torch.zeros(8, dtype=torch.long), cols=torch.arange(8) * 4 // 8)
    runner = _quietly(MultiAgentRunner, env, cfg.to_rsl_rl_dict("pin2"), log_dir=str(log_dir), device="cpu",
                      stage1_checkpoint=stage1)
    recorder = _Recorder(runner, env)
    _quietly(runner.learn, 2)
    out = recorder.numbers(runner.cfg["num_steps_per_env"])
    out.update(tau=runner.gate.tau, blind_actor=_param_stats(runner.alg.actor),
               percep_actor=_param_stats(runner.percep_alg.actor), percep_critic=_param_stats(runner.percep_alg.critic))
    return out


def pinned_numbers() -> dict:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            stage1 = stage1_numbers(Path(tmp) / "s1")
            stage2 = stage2_numbers(Path(tmp) / "s2", Path(tmp) / "s1" / "model_2.pt")
    finally:
        torch.set_num_threads(previous)
    return {"stage1": stage1, "stage2": stage2}


def _assert_close(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), f"{where}: keys {sorted(got)} != {sorted(want)}"
        for key in want:
            _assert_close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, list):
        assert len(got) == len(want), f"{where}: {len(got)} entries, pinned {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_close(g, w, f"{where}[{i}]")
    else:
        assert math.isclose(got, want, rel_tol=REL, abs_tol=ABS), f"{where}: {got!r} != pinned {want!r}"


@pytest.fixture(scope="module")
def numbers():
    return pinned_numbers()


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_the_first_two_iterations_match_the_pinned_numbers(numbers, stage):
    _assert_close(numbers[stage], json.loads(PINNED.read_text())[stage], stage)


if __name__ == "__main__":
    PINNED.parent.mkdir(parents=True, exist_ok=True)
    PINNED.write_text(json.dumps(pinned_numbers(), indent=1) + "\n")
    print(f"wrote {PINNED}")
