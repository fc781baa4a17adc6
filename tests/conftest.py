"""Fixtures shared by the test modules."""

import contextlib
import io

import pytest
import torch


@pytest.fixture
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # Warp's CPU kernels and torch's thread pool contend on 2 cores
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def stage1_path(tmp_path_factory):
    """A one-iteration stage-1 run on the fake env: blind agent, trained VAE, measured tau (model_1.pt)."""
    from configs.train import stage1_blind
    from mbc_rl.runners.roa_runner import RoaRunner
    from tests.fake_env import FakeLeggedEnv

    torch.manual_seed(0)
    cfg = stage1_blind()
    cfg.vae.mini_batch_size = 64
    log_dir = tmp_path_factory.mktemp("stage1") / "run"
    with contextlib.redirect_stdout(io.StringIO()):
        RoaRunner(FakeLeggedEnv(num_envs=8), cfg.to_rsl_rl_dict("s1"), log_dir=str(log_dir)).learn(1)
    return log_dir / "model_1.pt"
