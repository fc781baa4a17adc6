"""scripts/kl_probe.py: the KL each minibatch of a stage-1 update reads, by who moved the actor."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.kl_probe import probe  # noqa: E402


def trained_twice(stage1_path, tmp_path) -> Path:
    """stage1_path plus one PPO iteration: a checkpoint whose PPO Adam has moments (the fixture's has none yet)."""
    import contextlib
    import io

    from configs.train import stage1_blind
    from mbc_rl.runners.roa_runner import RoaRunner
    from tests.fake_env import FakeLeggedEnv

    cfg = stage1_blind()
    cfg.vae.mini_batch_size = 64
    with contextlib.redirect_stdout(io.StringIO()):
        runner = RoaRunner(FakeLeggedEnv(num_envs=8), cfg.to_rsl_rl_dict("s1"), log_dir=str(tmp_path))
        runner.load(str(stage1_path))
        runner.learn(1)
    return tmp_path / "model_2.pt"


def test_every_variant_starts_from_the_same_state_and_the_estimator_alone_moves_the_kl(one_thread, stage1_path,
                                                                                       tmp_path):
    checkpoint = trained_twice(stage1_path, tmp_path)
    variants = {"ppo": (True, False), "ppo again": (True, False), "estimator alone": (False, True),
                "neither": (False, False)}
    out = probe(str(checkpoint), num_envs=4, warmup=0, lr=1e-3, adaptive=False, seed=0, env_set=[],
                variants=variants)
    v = out["variants"]
    assert all(len(r["kl"]) == len(v["ppo"]["kl"]) > 1 and r["kl"][0] == 0.0 for r in v.values())
    assert v["ppo"]["kl"] == v["ppo again"]["kl"]  # a replay restores the Adam moments too
    assert max(v["neither"]["kl"]) == 0.0
    assert max(v["estimator alone"]["kl"]) > 0.0  # v_hat is an actor input: the estimator's steps move the policy
