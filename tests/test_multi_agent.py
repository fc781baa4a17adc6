"""Stage 2: the MultiAgentRunner (summed action, the agents' input order, separate optimizers, stage-1 hand-off,
checkpoints and resume, the deploy controller), the perception gate and P by hand, the ablation switches, and
`train.py --stage 1` then `--stage 2` on the real env."""

from __future__ import annotations

import contextlib
import io
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from configs.overrides import apply_overrides
from configs.terrain import TERRAIN_TYPES
from configs.train import train_cfg
from mbc_rl import checkpoint as ckpt
from mbc_rl.algorithms.perception_gate import GateStatistics, PerceptionGate, gated_action_penalty
from mbc_rl.modules.heightmap_vae import HeightmapVAE
from mbc_rl.checkpoint import MULTI_AGENT_FORMAT
from mbc_rl.controller import load_controller
from mbc_rl.modules.mbc_policy import MbcDeployPolicy, load_mbc_policy
from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
from mbc_rl.runners.stage1_handoff import adopt_architecture, needs_stage1, resolve_stage1_checkpoint
from tests.fake_env import FakeLeggedEnv
from tests.test_roa_runner import scalars

REPO = Path(__file__).resolve().parents[1]
TYPES = ("slope", "stairs_up", "gap", "pillars")  # the fake env's four terrain columns


class TerrainFakeEnv(FakeLeggedEnv):
    """The fake env with a 1 x 4 tile grid (two envs per column), so the per-terrain gate logs have types."""

    def __init__(self, num_envs: int = 8, seed: int = 0, device: str = "cpu") -> None:
        super().__init__(num_envs=num_envs, seed=seed, device=device)
        self.terrain = SimpleNamespace(tile_type_ids=np.array([[TERRAIN_TYPES.index(t) for t in TYPES]]))
        self.curriculum = SimpleNamespace(levels=torch.zeros(num_envs, dtype=torch.long, device=device),
                                          cols=torch.arange(num_envs, device=device) * len(TYPES) // num_envs)


def quietly(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def stage2_dict(**overrides) -> dict:
    cfg = train_cfg(stage=2)
    cfg.runner.save_interval = 2
    apply_overrides(cfg, overrides)
    return cfg.to_rsl_rl_dict("s2")


def make_runner(stage1: Path | None, log_dir: Path | None = None, seed: int = 0, **overrides) -> MultiAgentRunner:
    torch.manual_seed(seed)
    return quietly(MultiAgentRunner, TerrainFakeEnv(num_envs=8, seed=seed), stage2_dict(**overrides),
                   log_dir=None if log_dir is None else str(log_dir), stage1_checkpoint=stage1)


def rollout(runner: MultiAgentRunner, it: int = 1) -> None:
    """One rollout into both storages (iteration `it`: 1 is a PPO iteration, 0 a history-encoder one)."""
    runner.alg.begin_iteration(it)
    runner.collect_rollout(runner.env.get_observations())


def clear(runner: MultiAgentRunner) -> None:
    runner.alg.storage.clear()
    runner.percep_alg.storage.clear()


def params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {name: p.detach().clone() for name, p in module.named_parameters()}


def changed(before: dict[str, torch.Tensor], module: torch.nn.Module) -> bool:
    return any(not torch.equal(before[name], p) for name, p in module.named_parameters())


# --- the env sees the summed action; each actor sees the other's action ---------------------------------------------
def gae_returns(rewards, values, dones, last_values, gamma: float, lam: float) -> torch.Tensor:
    """Reference GAE(gamma, lambda) returns, written out independently of rsl-rl."""
    returns, advantage = torch.zeros_like(values), torch.zeros_like(last_values)
    for t in reversed(range(values.shape[0])):
        next_values = last_values if t == values.shape[0] - 1 else values[t + 1]
        alive = 1.0 - dones[t].float()
        advantage = rewards[t] + alive * gamma * next_values - values[t] + alive * gamma * lam * advantage
        returns[t] = advantage + values[t]
    return returns


def test_the_env_receives_the_summed_action_and_both_agents_learn_from_its_reward(stage1_path, monkeypatch):
    runner = make_runner(stage1_path, percep_policy__zero_init_output=False, percep_critic_from_blind=False)
    inner = runner.env.env
    received, rewards, time_outs = [], [], []
    original_step = inner.step

    def spy(actions):
        received.append(actions.clone())
        out = original_step(actions)
        rewards.append(out[1].clone())
        time_outs.append(out[3]["time_outs"].clone())
        return out

    monkeypatch.setattr(inner, "step", spy)
    runner.alg.begin_iteration(1)
    last_obs = runner.collect_rollout(runner.env.get_observations())
    blind, percep = runner.alg.storage, runner.percep_alg.storage
    assert len(received) == blind.actions.shape[0] == 21
    for t, actions in enumerate(received):
        assert torch.equal(actions, blind.actions[t] + percep.actions[t]), t
    assert percep.actions.abs().min() > 0 and not torch.allclose(blind.actions + percep.actions, blind.actions,
                                                                  atol=1e-2)
    # cooperative: each storage holds the env's reward, bootstrapped at time-outs with the agent's own value
    rewards, time_outs = torch.stack(rewards).unsqueeze(-1), torch.stack(time_outs).unsqueeze(-1).float()
    assert time_outs.any()
    for alg, st in ((runner.alg, blind), (runner.percep_alg, percep)):
        torch.testing.assert_close(st.rewards, rewards + alg.gamma * st.values * time_outs)
        with torch.no_grad():
            last_values = alg.critic(last_obs)
        torch.testing.assert_close(st.returns, gae_returns(st.rewards, st.values, st.dones, last_values, 0.99, 0.95))
    assert not torch.allclose(blind.values, percep.values)  # two critics, two sets of advantages


def test_each_actor_sees_the_others_action_in_the_stage2_order(stage1_path):
    """Blind at t sees the perceptive mean of t-1; perceptive at t sees the blind mean of t; critics see a_{t-1}."""
    runner = make_runner(stage1_path, percep_policy__zero_init_output=False)
    for it in (1, 0):  # a PPO iteration (z_priv) and a history-encoder iteration (z_hist)
        rollout(runner, it)
        blind_obs, percep_obs = runner.alg.storage.observations, runner.percep_alg.storage.observations
        dones = runner.alg.storage.dones.bool()
        blind_actor, percep_actor = runner.alg.actor, runner.percep_alg.actor
        latent = blind_actor.use_history_latent() if it == 0 else contextlib.nullcontext()
        with torch.no_grad(), latent:
            blind_mean = torch.stack([blind_actor(blind_obs[t]) for t in range(21)])
            percep_mean = torch.stack([percep_actor(percep_obs[t]) for t in range(21)])
            # what the actors' MLPs actually read: the other agent's action is the last 12 inputs
            assert torch.equal(blind_actor.get_latent(blind_obs[5])[:, -12:], blind_obs[5]["a_percep"])
            assert torch.equal(percep_actor.get_latent(percep_obs[5])[:, -12:], percep_obs[5]["a_blind_now"])
        torch.testing.assert_close(percep_obs["a_blind_now"], blind_mean)
        assert "proprio_history" not in percep_obs.keys()  # the perceptive storage keeps only what it reads
        assert percep_mean.abs().min() > 0 and dones.any()
        for t in range(1, 21):
            kept = ~dones[t - 1]
            expected = torch.where(kept, percep_mean[t - 1], torch.zeros_like(percep_mean[t - 1]))
            torch.testing.assert_close(blind_obs[t]["a_percep"], expected)
            applied = torch.where(kept, runner.alg.storage.actions[t - 1], torch.zeros(12))
            torch.testing.assert_close(blind_obs[t]["a_blind"], applied)  # the critics' a_blind: applied, t-1
        for key in ("a_percep", "a_blind"):  # both critics read the same global state
            assert key in runner.alg.critic.obs_groups and key in runner.percep_alg.critic.obs_groups
            torch.testing.assert_close(percep_obs[key], blind_obs[key])
        last_mean = percep_mean[-1]
        clear(runner)
    torch.testing.assert_close(runner.env.a_percep, torch.where(dones[-1], torch.zeros_like(last_mean), last_mean))


def test_a_zero_initialised_perceptive_agent_starts_as_the_blind_controller(stage1_path):
    runner = make_runner(stage1_path)
    obs = runner.env.get_observations()
    with torch.inference_mode():
        actions, agents = runner.act(obs)
        blind_mean, percep_mean = runner.alg.actor.output_mean, agents["a_percep"]
    a_percep = runner.percep_alg.transition.actions  # the sample
    torch.testing.assert_close(actions, agents["a_blind"] + a_percep)  # the env gets the summed sample
    assert torch.all(percep_mean == 0) and a_percep.abs().max() > 0  # mean 0, exploration noise only
    deploy = MbcDeployPolicy(runner.alg.get_policy(), runner.percep_alg.get_policy()).eval()
    actions, percep_part = deploy(obs["proprio"], obs["proprio_history"], obs["heightmap"], torch.zeros(8, 12))
    assert torch.all(percep_part == 0)
    torch.testing.assert_close(actions, runner.alg.actor.deploy_forward(obs))
    assert not torch.equal(blind_mean, torch.zeros_like(blind_mean))


def test_the_perceptive_noise_is_capped_at_its_initial_std(stage1_path):
    """The entropy bonus alone grew the perceptive std 0.25 -> 0.54 on the GPU: rsl-rl's std_range holds it down."""
    cap = train_cfg(stage=2).percep_policy.max_std
    runner = make_runner(stage1_path)
    distribution = runner.percep_alg.actor.distribution
    with torch.no_grad():
        distribution.std_param.fill_(2 * cap)  # where an unclamped parameter drifts
    with torch.inference_mode():
        _, agents = runner.act(runner.env.get_observations())
    a_percep, percep_mean = runner.percep_alg.transition.actions, agents["a_percep"]
    torch.testing.assert_close(distribution.std, torch.full_like(distribution.std, cap))
    assert (a_percep - percep_mean).std().item() < 1.3 * cap  # the sampled noise too, not only the logged std
    assert make_runner(stage1_path, percep_policy__max_std=1.0).percep_alg.actor.distribution.std_range[1] == 1.0


def test_a_stage2_file_gives_its_shapes_but_not_its_noise_bounds():
    """--init-weights stage2.pt with --train-set percep_policy.max_std=0.4 once trained under the file's 0.25 cap."""
    state = ckpt.load_checkpoint(Path(__file__).resolve().parents[1] / "resources/policies/go2_mbc/stage2.pt")
    assert state["train_cfg"]["percep"]["actor"]["distribution_cfg"]["std_range"] == [0.0, 0.25]
    own = stage2_dict(percep_policy__max_std=0.4, percep_policy__init_std=0.4)
    own["percep"]["actor"]["hidden_dims"] = [8]  # a shape the file overrides
    adopted = adopt_architecture(own, state)["percep"]["actor"]
    assert adopted["hidden_dims"] == state["train_cfg"]["percep"]["actor"]["hidden_dims"]
    assert adopted["distribution_cfg"]["std_range"] == [0.0, 0.4] and adopted["distribution_cfg"]["init_std"] == 0.4


# --- the gate and P ---------------------------------------------------------------------------------------------------
def test_penalty_equals_a_hand_computation_with_errors_on_both_sides_of_tau():
    torch.manual_seed(0)
    vae = HeightmapVAE(247)
    maps = torch.stack([torch.zeros(247), torch.full((247,), 0.3), torch.full((247,), -0.6), torch.ones(247)])
    errors = vae.reconstruction_error(maps)
    order = errors.argsort()
    tau = errors[order[1]].item()  # two maps at or below tau (one exactly on it), two above
    gate, gate_errors = PerceptionGate(vae, tau)(maps)
    torch.testing.assert_close(gate_errors, errors)
    expected_gate = torch.zeros(4)
    expected_gate[order[:2]] = 1.0
    assert torch.equal(gate, expected_gate)

    mu = torch.tensor([[1.0, 2.0] + [0.0] * 10, [0.0] * 11 + [3.0], [0.5] * 12, [-1.0, 1.0, -1.0] + [0.0] * 9])
    sums = [1.0 + 4.0, 9.0, 12 * 0.25, 3.0]  # sum_j mu_ij^2 per sample
    hand = sum(sums[i] for i in order[:2].tolist()) / 4  # (1/m) sum_i I_i sum_j mu_ij^2, m = 4
    assert gated_action_penalty(mu, gate).item() == pytest.approx(hand)
    assert gated_action_penalty(mu, PerceptionGate(vae, tau, mode="always")(maps)[0]).item() == pytest.approx(
        sum(sums) / 4)
    assert gated_action_penalty(mu, PerceptionGate(None, None, mode="never")(maps)[0]).item() == 0.0

    # the gradient of P w.r.t. the mean actions: 2 mu_i / m on familiar samples, 0 on unfamiliar ones
    mu = mu.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(gated_action_penalty(mu, gate), mu)
    torch.testing.assert_close(grad, 2 * mu.detach() * gate.view(-1, 1) / 4)

    stats = GateStatistics(len(TERRAIN_TYPES), "cpu")
    groups = torch.tensor([TERRAIN_TYPES.index(t) for t in ("slope", "slope", "gap", "gap")])
    stats.add(gate, errors, mu.detach(), groups)
    summary = stats.summary(TERRAIN_TYPES)
    assert summary["P"] == pytest.approx(hand) and summary["rate"] == pytest.approx(0.5)
    assert summary["rate/slope"] == pytest.approx(gate[:2].mean().item())
    assert summary["P/gap"] == pytest.approx(sum(sums[i] * gate[i].item() for i in (2, 3)) / 2)
    assert summary["share/gap"] == 0.5 and "rate/pillars" not in summary


def test_the_penalty_gradient_reaches_only_the_perceptive_actor(stage1_path):
    runner = make_runner(stage1_path, percep_policy__zero_init_output=False)
    rollout(runner)
    batch = next(iter(runner.percep_alg.storage.mini_batch_generator(4, 1)))
    gate = torch.zeros_like(batch.observations["percep_gate"])
    gate[::2] = 1.0
    batch.observations["percep_gate"] = gate  # familiar and unfamiliar samples in one batch
    modules = {"percep_mlp": runner.percep_alg.actor.mlp, "percep_std": runner.percep_alg.actor.distribution,
               "percep_critic": runner.percep_alg.critic, "blind_actor": runner.alg.actor,
               "blind_critic": runner.alg.critic, "vae": runner.vae}

    def reached() -> set[str]:
        return {name for name, m in modules.items()
                if any(p.grad is not None and p.grad.abs().sum() > 0 for p in m.parameters())}

    losses = runner.percep_alg.ppo_losses(batch)
    assert losses["action_penalty"] > 0 and losses["gate_rate"].item() == pytest.approx(0.5)
    losses["action_penalty"].backward()
    assert reached() == {"percep_mlp"}
    runner.percep_alg.optimizer.zero_grad()
    runner.percep_alg.ppo_losses(batch)["total"].backward()
    assert reached() == {"percep_mlp", "percep_std", "percep_critic"}
    assert not any(p.requires_grad for p in runner.vae.parameters())


# --- stage-1 hand-off, separate optimizers -------------------------------------------------------------------------
def test_the_blind_agent_starts_as_the_stage1_checkpoint(stage1_path):
    state = ckpt.load_checkpoint(stage1_path)
    runner = make_runner(stage1_path)
    for module, key in ((runner.alg.actor, "actor_state_dict"), (runner.alg.critic, "critic_state_dict"),
                        (runner.vae, "vae_state_dict")):
        saved = state[key]
        assert set(saved) == set(module.state_dict())
        assert all(torch.equal(saved[k], v) for k, v in module.state_dict().items()), key
    assert runner.gate.tau == state["vae_tau"] and runner.stage1_info["tau_source"] == "stage1"
    for k, v in runner.percep_alg.critic.state_dict().items():  # the perceptive critic starts as a copy
        assert torch.equal(v, state["critic_state_dict"][k])
    assert runner.alg.learning_rate == 1e-5 and runner.percep_alg.learning_rate == 1e-4
    assert runner.alg.optimizer.param_groups[0]["lr"] == 1e-5 and runner.percep_alg.optimizer.param_groups[0]["lr"] \
        == 1e-4
    assert not runner.vae.training


def test_each_agents_optimizer_touches_only_its_own_parameters(stage1_path):
    runner = make_runner(stage1_path, percep_policy__zero_init_output=False)
    blind, percep = runner.alg, runner.percep_alg

    def ids(*modules) -> set[int]:
        return {id(p) for m in modules for p in m.parameters()}

    def in_optimizer(opt) -> set[int]:
        return {id(p) for group in opt.param_groups for p in group["params"]}

    blind_opt = in_optimizer(blind.optimizer) | in_optimizer(blind.history_encoder_optimizer) | \
        in_optimizer(blind.estimator_optimizer)
    assert blind_opt == ids(blind.actor, blind.critic)
    assert in_optimizer(percep.optimizer) == ids(percep.actor, percep.critic)
    assert not blind_opt & ids(percep.actor, percep.critic, runner.vae)
    optimizers = (blind.optimizer, blind.history_encoder_optimizer, blind.estimator_optimizer, percep.optimizer,
                  runner.vae_trainer.optimizer)
    assert all(group["fused"] for opt in optimizers for group in opt.param_groups)  # one kernel per step
    assert percep.optimizer.param_groups[0]["lr"] == 1e-4  # rebuilt with the agent's rate

    rollout(runner)
    everything = {"blind_actor": blind.actor, "blind_critic": blind.critic, "percep_actor": percep.actor,
                  "percep_critic": percep.critic, "vae": runner.vae}
    before = {name: params(m) for name, m in everything.items()}
    blind.update()
    assert {name for name, m in everything.items() if changed(before[name], m)} == {"blind_actor", "blind_critic"}
    before = {name: params(m) for name, m in everything.items()}
    percep.update()
    assert {name for name, m in everything.items() if changed(before[name], m)} == {"percep_actor", "percep_critic"}
    assert blind.learning_rate == 1e-5 and percep.learning_rate == 1e-4  # fixed rates


# --- ablation switches ---------------------------------------------------------------------------------------------
def test_ablation_switches(stage1_path):
    state = ckpt.load_checkpoint(stage1_path)
    off = make_runner(stage1_path, gate__regularizer=False)
    assert off.percep_alg.action_penalty_coef == 0.0 and off.gate.mode == "vae"  # the gate is still logged

    no_vae = make_runner(stage1_path, gate__use_vae=False)
    assert no_vae.percep_alg.action_penalty_coef == 0.01
    maps = no_vae.env.get_observations()["heightmap"]
    assert torch.all(no_vae.gate(maps)[0] == 1.0)  # penalty everywhere

    scratch = make_runner(stage1_path, blind_pretrained=False, seed=3)
    assert not torch.equal(scratch.alg.actor.state_dict()["mlp.0.weight"], state["actor_state_dict"]["mlp.0.weight"])
    assert torch.equal(scratch.vae.state_dict()["encoder.0.weight"], state["vae_state_dict"]["encoder.0.weight"])

    bare = stage2_dict(blind_pretrained=False, gate__use_vae=False)
    assert not needs_stage1(bare) and needs_stage1(stage2_dict())
    assert make_runner(None, blind_pretrained=False, gate__use_vae=False).initialized_from == "scratch"

    adaptive = make_runner(stage1_path, adaptive_lr=True)
    assert adaptive.alg.schedule == adaptive.percep_alg.schedule == "adaptive"

    with pytest.raises(RuntimeError, match="stage1_checkpoint"):
        make_runner(None).learn(1)


def test_a_missing_or_wrong_stage1_checkpoint_is_a_clear_error(tmp_path, stage1_path):
    with pytest.raises(FileNotFoundError, match="--stage 1.*--stage1-checkpoint"):
        resolve_stage1_checkpoint(tmp_path, "go2_mbc")
    with pytest.raises(FileNotFoundError, match="no such file"):
        resolve_stage1_checkpoint(tmp_path, "go2_mbc", str(tmp_path / "nope.pt"))
    assert resolve_stage1_checkpoint(tmp_path, "go2_mbc", str(stage1_path.parent)) == stage1_path
    ckpt.atomic_save({"format": MULTI_AGENT_FORMAT}, tmp_path / "model_3.pt")
    with pytest.raises(ValueError, match="not a stage-1 checkpoint"):
        resolve_stage1_checkpoint(tmp_path, "go2_mbc", str(tmp_path / "model_3.pt"))


# --- a run: checkpoints, TensorBoard, resume, the deploy controller --------------------------------------------------
@pytest.fixture(scope="module")
def stage2_run(stage1_path, tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("stage2") / "run"
    runner = make_runner(stage1_path, log_dir=log_dir)
    quietly(runner.learn, 2)  # iteration 0: history encoder (blind), iteration 1: PPO (blind); PPO (perceptive)
    return runner, log_dir


def test_a_run_writes_both_agents_the_vae_and_tau_and_logs_them(stage2_run, stage1_path):
    runner, log_dir = stage2_run
    state = ckpt.load_checkpoint(log_dir / "model_2.pt")
    assert state["format"] == MULTI_AGENT_FORMAT and state["iter"] == 2
    assert set(state["blind"]) == {"actor_state_dict", "critic_state_dict", "optimizer_state_dict",
                                   "history_encoder_optimizer_state_dict", "estimator_optimizer_state_dict"}
    assert set(state["percep"]) == {"actor_state_dict", "critic_state_dict", "optimizer_state_dict"}
    assert state["tau"] == ckpt.load_checkpoint(stage1_path)["vae_tau"] == runner.gate.tau
    assert state["stage1"]["checkpoint"] == str(stage1_path) and "vae_state_dict" in state
    logged = scalars(log_dir)
    losses = {tag: v for tag, v in logged.items() if tag.startswith("Loss/")}
    assert all(math.isfinite(x) for values in losses.values() for x in values.values())
    assert set(losses["Loss/blind/history_encoder"]) == {0}
    for tag in ("surrogate", "value", "entropy", "roa_reg"):
        assert set(losses[f"Loss/blind/{tag}"]) == {1}
    for tag in ("surrogate", "value", "entropy", "action_penalty", "gate_rate"):
        assert set(losses[f"Loss/percep/{tag}"]) == {0, 1}
    assert logged["LearningRate/blind"] == {0: pytest.approx(1e-5), 1: pytest.approx(1e-5)}
    assert logged["LearningRate/percep"] == {0: pytest.approx(1e-4), 1: pytest.approx(1e-4)}
    for tag in ["Gate/rate", "Gate/P", "Gate/recon_error", "Gate/tau", "Train/mean_reward",
                "Agent/blind/mean_step_reward", "Agent/percep/mean_step_reward"] + \
            [f"Gate/{q}/{t}" for q in ("rate", "P", "recon_error", "share") for t in TYPES]:
        assert set(logged[tag]) == {0, 1}, tag
    assert logged["Gate/P"][0] == 0.0  # zero-initialised perceptive mean: nothing to penalise at first


def test_resume_restores_both_agents_and_continues(stage2_run):
    first, log_dir = stage2_run
    state = ckpt.load_checkpoint(log_dir / "model_2.pt")
    torch.manual_seed(5)
    second = quietly(MultiAgentRunner, TerrainFakeEnv(num_envs=8, seed=5), adopt_architecture(stage2_dict(), state),
                     log_dir=str(log_dir))
    second.load(str(log_dir / "model_2.pt"))
    assert second.current_learning_iteration == 2 and second.gate.tau == first.gate.tau
    for a, b in [(first.alg.actor, second.alg.actor), (first.alg.critic, second.alg.critic),
                 (first.percep_alg.actor, second.percep_alg.actor), (first.percep_alg.critic, second.percep_alg.critic),
                 (first.vae, second.vae)]:
        assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    for a, b in [(first.alg.optimizer, second.alg.optimizer),
                 (first.percep_alg.optimizer, second.percep_alg.optimizer)]:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa["param_groups"][0]["lr"] == sb["param_groups"][0]["lr"]
        assert all(torch.equal(s["exp_avg"], sb["state"][k]["exp_avg"]) for k, s in sa["state"].items())
    quietly(second.learn, 1)
    assert ckpt.load_checkpoint(log_dir / "model_3.pt")["iter"] == 3
    assert set(scalars(log_dir)["Loss/percep/surrogate"]) == {0, 1, 2}


def test_the_deploy_controller_from_a_checkpoint(stage2_run, tmp_path):
    runner, log_dir = stage2_run
    deploy = load_mbc_policy(log_dir / "model_2.pt")
    obs = runner.env.get_observations()
    last = torch.randn(8, 12)
    with torch.no_grad():
        actions, a_percep = deploy(obs["proprio"], obs["proprio_history"], obs["heightmap"], last)
        o = obs.copy()
        o["a_percep"] = last
        a_blind = runner.alg.actor.deploy_forward(o)
        o["a_blind_now"] = a_blind
        torch.testing.assert_close(a_percep, runner.percep_alg.actor.deploy_forward(o))
    torch.testing.assert_close(actions, a_blind + a_percep)

    torch.jit.script(deploy).save(str(tmp_path / "policy.pt"))
    scripted = torch.jit.load(str(tmp_path / "policy.pt"))
    dark = torch.zeros_like(obs["heightmap"])  # lidar off: the controller runs on a zero height map
    for heightmap in (obs["heightmap"], dark):
        torch.testing.assert_close(scripted(obs["proprio"], obs["proprio_history"], heightmap, last),
                                   deploy(obs["proprio"], obs["proprio_history"], heightmap, last))

    controller = load_controller(log_dir / "model_2.pt")  # play / eval: it holds a_percep_{t-1} per robot
    first = controller.act(obs)
    torch.testing.assert_close(first.a_percep, a_percep_for(deploy, obs, torch.zeros(8, 12)))
    torch.testing.assert_close(first.actions, first.a_blind + first.a_percep)
    dones = torch.zeros(8, dtype=torch.bool)
    dones[:3] = True
    controller.reset_envs(dones)
    assert torch.all(controller.last_a_percep[:3] == 0) and torch.isfinite(first.actions).all()


def a_percep_for(deploy, obs, last: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return deploy(obs["proprio"], obs["proprio_history"], obs["heightmap"], last)[1]


# --- train.py, stage 1 then stage 2, on the real env (CI smoke) ----------------------------------------------------
TINY_TERRAIN = ["--set", "terrain.num_rows=2", "--set", "terrain.num_cols=7", "--set", "terrain.tile_size=4.0",
                "--set", "terrain.border_size=2.0", "--set", "terrain.platform_size=1.5"]


def test_train_py_stage1_then_stage2_then_resume_on_the_real_env(tmp_path):
    def train(*extra: str) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "train.py", "--task", "go2_mbc", "--num-envs", "8", "--device", "cpu", "--log-dir",
               str(tmp_path), *TINY_TERRAIN, *extra]
        done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        return done

    missing = subprocess.run([sys.executable, "train.py", "--stage", "2", "--device", "cpu", "--log-dir",
                              str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert missing.returncode != 0 and "--stage1-checkpoint" in missing.stderr and "--stage 1" in missing.stderr

    train("--stage", "1", "--max-iterations", "2")
    (stage1_run,) = (tmp_path / "go2_mbc").iterdir()
    second = train("--stage", "2", "--max-iterations", "2")  # the latest stage-1 checkpoint by default
    assert str(stage1_run / "model_2.pt") in second.stdout
    assert sum(line.startswith("[it ") for line in second.stdout.splitlines()) == 2
    (run,) = (tmp_path / "go2_mbc_stage2").iterdir()
    state = ckpt.load_checkpoint(run / "model_2.pt")
    assert state["format"] == MULTI_AGENT_FORMAT and state["iter"] == 2 and math.isfinite(state["tau"])
    assert state["train_cfg"]["gate"]["mode"] == "vae"

    resumed = train("--stage", "2", "--max-iterations", "1", "--resume")
    assert "resumed" in resumed.stdout and "[it 3/3]" in resumed.stdout
    assert ckpt.load_checkpoint(run / "model_3.pt")["iter"] == 3
    logged = scalars(run)
    losses = {tag: v for tag, v in logged.items() if tag.startswith("Loss/")}
    assert {"Loss/blind/surrogate", "Loss/blind/history_encoder", "Loss/percep/surrogate",
            "Loss/percep/action_penalty"} <= set(losses)
    assert all(math.isfinite(x) for values in losses.values() for x in values.values())
    assert set(logged["Gate/rate"]) == {0, 1, 2} and set(logged["Gate/P"]) == {0, 1, 2}
    assert any(tag.startswith("Gate/rate/") for tag in logged)  # per terrain type
