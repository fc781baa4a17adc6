"""runner.cuda_graph_update (mbc_rl/algorithms/graphed_update.py): the static-buffer path trains exactly as the eager
update, the steps it captures make no host reads, a clear error where graphs cannot run, checkpoints that resume
without graphs; on a CUDA machine, captured graphs give the eager update's parameters."""

from __future__ import annotations

import contextlib
import io

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from configs.train import stage1_blind, train_cfg
from mbc_rl.algorithms.graphed_update import GraphedUpdate, make_capturable
from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.roa_runner import RoaRunner
from tests.fake_env import FakeLeggedEnv
from tests.test_multi_agent import TerrainFakeEnv

HOST_READS = {torch.ops.aten._local_scalar_dense.default, torch.ops.aten.nonzero.default,
              torch.ops.aten.masked_select.default, torch.ops.aten._unique2.default}


# random draws: the H100 refused to capture the sample rsl-rl's actor(obs, stochastic_output=True) draws (session 6)
RANDOM_OPS = {"normal", "normal_", "uniform_", "bernoulli", "bernoulli_", "rand", "randn", "randint", "randperm",
              "multinomial", "exponential_", "random_"}


class NoHostReads(TorchDispatchMode):
    """Fails on any op that makes the host wait for the device, or draws random numbers: neither may be inside a
    CUDA graph of ours."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in HOST_READS:
            raise AssertionError(f"host read inside a captured step: {func}")
        if func.overloadpacket.__name__ in RANDOM_OPS:
            raise AssertionError(f"random draw inside a captured step: {func}")
        return func(*args, **(kwargs or {}))


class CheckedStatic(GraphedUpdate):
    """The static-buffer path on the CPU, every step run under NoHostReads."""

    def __init__(self) -> None:
        super().__init__("cpu", capture=False)
        self.steps: list[str] = []

    def run(self, name, step, batch, optimizers):
        self.steps.append(name)
        with NoHostReads():
            return super().run(name, step, batch, optimizers)


def quietly(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def learn(runner, iterations: int) -> None:
    """`runner.learn` from a fixed RNG state: two runners then see the same rollouts."""
    torch.manual_seed(123)
    quietly(runner.learn, iterations)


def stage1_runner(device: str = "cpu", schedule: str = "fixed", graph: bool = False, seed: int = 0) -> RoaRunner:
    torch.manual_seed(seed)
    cfg = stage1_blind()
    cfg.vae.mini_batch_size = 64
    cfg.ppo.schedule = schedule
    cfg.runner.tf32_matmul = False
    cfg.runner.cuda_graph_update = graph
    return quietly(RoaRunner, FakeLeggedEnv(num_envs=8, device=device, seed=seed), cfg.to_rsl_rl_dict("g"),
                   log_dir=None, device=device)


def stage2_runner(stage1_path, device: str = "cpu", graph: bool = False, seed: int = 0) -> MultiAgentRunner:
    torch.manual_seed(seed)
    cfg = train_cfg(stage=2)
    cfg.runner.tf32_matmul = False
    cfg.runner.cuda_graph_update = graph
    cfg.percep_policy.zero_init_output = False  # both agents' updates matter from the first minibatch
    return quietly(MultiAgentRunner, TerrainFakeEnv(num_envs=8, seed=seed, device=device), cfg.to_rsl_rl_dict("g"),
                   log_dir=None, device=device, stage1_checkpoint=stage1_path)


def assert_same_parameters(a: torch.nn.Module, b: torch.nn.Module, **tol) -> None:
    for (name, pa), pb in zip(a.named_parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, msg=name, **tol)


# --- CPU: the data path the graphs replay ------------------------------------------------------------------------
def test_the_static_path_trains_stage1_exactly_as_the_eager_update():
    eager, static = stage1_runner(), stage1_runner()
    static.alg.graphed = CheckedStatic()
    learn(eager, 2)  # iteration 0: history encoder + estimator; iteration 1: PPO + estimator
    learn(static, 2)
    assert set(static.alg.graphed.steps) == {"history_encoder", "ppo", "estimator"}
    for name in ("actor", "critic"):
        assert_same_parameters(getattr(eager.alg, name), getattr(static.alg, name), rtol=0, atol=0)


def test_the_static_path_trains_stage2_exactly_as_the_eager_update(stage1_path):
    eager, static = stage2_runner(stage1_path), stage2_runner(stage1_path)
    static.alg.graphed, static.percep_alg.graphed = CheckedStatic(), CheckedStatic()
    learn(eager, 2)
    learn(static, 2)
    assert "ppo" in static.percep_alg.graphed.steps and "ppo" in static.alg.graphed.steps
    for e, s in ((eager.alg, static.alg), (eager.percep_alg, static.percep_alg)):
        assert_same_parameters(e.actor, s.actor, rtol=0, atol=0)
        assert_same_parameters(e.critic, s.critic, rtol=0, atol=0)


def test_a_kl_adaptive_rate_adapts_on_the_device_as_the_eager_rule_on_the_host():
    eager, static = stage1_runner(schedule="adaptive"), stage1_runner(schedule="adaptive")
    static.alg.graphed = CheckedStatic()  # a host read of the KL inside the step would fail here
    start = eager.alg.learning_rate
    learn(eager, 2)
    learn(static, 2)
    assert eager.alg.learning_rate != start  # the rule acted on this data
    rate = static.alg.optimizer.param_groups[0]["lr"]
    assert torch.is_tensor(rate) and float(rate) == static.alg.learning_rate  # read back for the logs
    assert static.alg.learning_rate == eager.alg.learning_rate
    for name in ("actor", "critic"):
        assert_same_parameters(getattr(eager.alg, name), getattr(static.alg, name), rtol=0, atol=0)


def test_graphs_are_the_default_and_a_cpu_run_updates_eagerly(stage1_path):
    assert train_cfg(stage=1).runner.cuda_graph_update and train_cfg(stage=2).runner.cuda_graph_update
    assert stage1_runner(graph=True).alg.graphed is None
    runner = stage2_runner(stage1_path, graph=True)
    assert runner.alg.graphed is None and runner.percep_alg.graphed is None


def test_a_capture_off_cuda_is_a_clear_error():
    with pytest.raises(ValueError, match="runner.cuda_graph_update=False"):
        GraphedUpdate("cpu")


def test_a_graphed_runs_checkpoint_resumes_without_graphs():
    runner = stage1_runner()
    for optimizer in (runner.alg.optimizer, runner.alg.estimator_optimizer):
        make_capturable(optimizer, torch.device("cpu"))  # as a capture leaves them: tensor rate, capturable
    saved = runner.alg.save()
    for key in ("optimizer_state_dict", "estimator_optimizer_state_dict"):
        group = saved[key]["param_groups"][0]
        assert isinstance(group["lr"], float) and group["capturable"] is False
    fresh = stage1_runner(seed=1)
    fresh.alg.load(saved, None, True)
    learn(fresh, 2)  # eager CPU Adam steps on the loaded states
    assert all(torch.isfinite(p).all() for p in fresh.alg.actor.parameters())


# --- CUDA: the captured graphs --------------------------------------------------------------------------------------
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")


def one_iteration(runner, it: int) -> None:
    """Iteration `it` alone (0: history encoder + estimator, 1: PPO + estimator), from the same RNG state: the
    compared runners collect the same rollout, whatever RNG draws their updates made before."""
    runner.current_learning_iteration = it
    learn(runner, 1)


@cuda
@pytest.mark.parametrize("it, captured", [(0, {"history_encoder", "estimator"}), (1, {"ppo", "estimator"})])
def test_captured_graphs_train_stage1_as_the_eager_update(it, captured):
    torch.backends.cuda.matmul.allow_tf32 = False
    eager, graphed = stage1_runner("cuda"), stage1_runner("cuda", graph=True)
    one_iteration(eager, it)
    one_iteration(graphed, it)
    assert set(graphed.alg.graphed.graphs) == captured  # 20 calls each: 3 warm-up, the capture, 16 replays
    for name in ("actor", "critic"):
        assert_same_parameters(getattr(eager.alg, name), getattr(graphed.alg, name), rtol=1e-4, atol=1e-5)


@cuda
@pytest.mark.parametrize("it", [0, 1])
def test_captured_graphs_train_stage2_as_the_eager_update(stage1_path, it):
    torch.backends.cuda.matmul.allow_tf32 = False
    eager, graphed = stage2_runner(stage1_path, "cuda"), stage2_runner(stage1_path, "cuda", graph=True)
    one_iteration(eager, it)
    one_iteration(graphed, it)
    assert "estimator" in graphed.alg.graphed.graphs and "ppo" in graphed.percep_alg.graphed.graphs
    for e, g in ((eager.alg, graphed.alg), (eager.percep_alg, graphed.percep_alg)):
        assert_same_parameters(e.actor, g.actor, rtol=1e-4, atol=1e-5)
        assert_same_parameters(e.critic, g.critic, rtol=1e-4, atol=1e-5)


@cuda
def test_captured_graphs_with_a_kl_adaptive_rate_train_and_stay_finite():
    runner = stage1_runner("cuda", schedule="adaptive", graph=True)
    start = runner.alg.learning_rate
    learn(runner, 3)
    assert "ppo" in runner.alg.graphed.graphs and runner.alg.learning_rate != start
    assert float(runner.alg.optimizer.param_groups[0]["lr"]) == pytest.approx(runner.alg.learning_rate)
    assert all(torch.isfinite(p).all() for p in runner.alg.actor.parameters())
