"""RoaRunner and checkpoints: atomic saves, run lookup, a 2-iteration smoke run with resume, the stage-2 hand-off,
and `train.py` on the real env."""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from configs.train import stage1_blind
from mbc_rl import checkpoint as ckpt
from mbc_rl.agent_obs import AgentActionObs
from mbc_rl.runners.roa_runner import RoaRunner
from tests.fake_env import FakeLeggedEnv

REPO = Path(__file__).resolve().parents[1]


def make_runner(log_dir: Path | None, num_envs: int = 8, seed: int = 0) -> RoaRunner:
    torch.manual_seed(seed)
    cfg = stage1_blind()
    cfg.runner.save_interval = 2
    cfg.vae.mini_batch_size = 64
    with contextlib.redirect_stdout(io.StringIO()):
        return RoaRunner(FakeLeggedEnv(num_envs=num_envs, seed=seed), cfg.to_rsl_rl_dict("test"),
                         log_dir=None if log_dir is None else str(log_dir), device="cpu")


def quietly(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()) as out:
        result = fn(*args, **kwargs)
    return result, out.getvalue()


def scalars(log_dir: Path) -> dict[str, dict[int, float]]:
    out: dict[str, dict[int, float]] = {}
    for event_file in sorted(log_dir.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(event_file))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, {}).update({e.step: e.value for e in acc.Scalars(tag)})
    return out


# --- atomic saves and lookup -------------------------------------------------------------------------------------
def test_atomic_save_writes_and_leaves_no_temporary(tmp_path):
    path = ckpt.atomic_save({"a": torch.ones(3)}, tmp_path / "run" / "model_1.pt")
    assert torch.equal(ckpt.load_checkpoint(path)["a"], torch.ones(3))
    assert os.listdir(tmp_path / "run") == ["model_1.pt"]


def test_a_failed_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "model_5.pt"
    ckpt.atomic_save({"version": "old"}, path)

    def crash_midway(obj, f):
        f.write(b"partial bytes of a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", crash_midway)
    with pytest.raises(OSError):
        ckpt.atomic_save({"version": "new"}, path)
    monkeypatch.undo()
    assert ckpt.load_checkpoint(path)["version"] == "old"
    assert os.listdir(tmp_path) == ["model_5.pt"]


def test_resume_lookup_finds_the_latest_run_and_checkpoint(tmp_path):
    root = tmp_path / "logs"
    for run, its in [("2026-01-01_10-00-00_a", [10, 200, 30]), ("2026-01-02_10-00-00_b", [5, 50]),
                     ("2026-01-03_10-00-00_c", [])]:
        (root / "exp" / run).mkdir(parents=True)
        for it in its:
            (root / "exp" / run / f"model_{it}.pt").write_bytes(b"x")
    latest = root / "exp" / "2026-01-02_10-00-00_b"
    assert ckpt.latest_run_dir(root, "exp") == latest  # run c has no checkpoint
    assert ckpt.resolve_checkpoint(root, "exp") == latest / "model_50.pt"
    assert ckpt.resolve_checkpoint(root, "exp", "5") == latest / "model_5.pt"
    assert ckpt.resolve_checkpoint(root, "exp", run_name="a").name == "model_200.pt"
    explicit = root / "exp" / "2026-01-01_10-00-00_a" / "model_30.pt"
    assert ckpt.resolve_checkpoint(root, "exp", str(explicit)) == explicit
    with pytest.raises(FileNotFoundError):
        ckpt.resolve_checkpoint(root, "exp", "7")
    with pytest.raises(FileNotFoundError):
        ckpt.resolve_checkpoint(root, "missing")


# --- the runner on the fake env --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """Two iterations (a history-encoder iteration, then a PPO one) in a fresh run directory."""
    log_dir = tmp_path_factory.mktemp("logs") / "run"
    runner = make_runner(log_dir)
    _, console = quietly(runner.learn, 2)
    return runner, log_dir, console


def test_two_iterations_write_a_checkpoint_with_the_vae_and_tau(trained_run):
    runner, log_dir, console = trained_run
    assert sorted(p.name for p in log_dir.glob("model_*.pt")) == ["model_2.pt"]
    state = ckpt.load_checkpoint(log_dir / "model_2.pt")
    assert state["format"] == ckpt.CHECKPOINT_FORMAT and state["iter"] == 2
    for key in ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "estimator_optimizer_state_dict",
                "history_encoder_optimizer_state_dict", "vae_state_dict", "vae_optimizer_state_dict",
                "vae_holdout_mask", "train_cfg", "obs_shapes"):
        assert key in state
    assert isinstance(state["vae_tau"], float) and math.isfinite(state["vae_tau"]) and state["vae_tau"] > 0
    assert state["vae_tau"] == runner.vae_trainer.tau and state["vae_tau_paper"] == 0.08
    assert state["obs_shapes"]["a_percep"] == (12,) and state["obs_shapes"]["a_blind"] == (12,)
    lines = [line for line in console.splitlines() if line.startswith("[it ")]
    assert len(lines) == 2 and all("steps/s" in line and "reward" in line and "ep len" in line for line in lines)


def test_tensorboard_has_every_loss_finite_and_the_env_logs(trained_run):
    _, log_dir, _ = trained_run
    logged = scalars(log_dir)
    losses = {tag: values for tag, values in logged.items() if tag.startswith("Loss/")}
    assert all(math.isfinite(v) for values in losses.values() for v in values.values())
    # Iteration 0 is a history-encoder iteration, iteration 1 a PPO iteration; VAE and estimator train in both
    assert set(losses["Loss/history_encoder"]) == {0}
    for tag in ("surrogate", "value", "entropy", "roa_reg", "action_penalty"):
        assert set(losses[f"Loss/{tag}"]) == {1}
    for tag in ("estimator", "vae_recon", "vae_kl", "vae_holdout_error", "learning_rate"):
        assert set(losses[f"Loss/{tag}"]) == {0, 1}
    assert logged["ROA/history_iteration"] == {0: 1.0, 1: 0.0}
    for tag in ("VAE/tau", "VAE/tau_paper", "/Episode_Reward/tracking", "/Curriculum/terrain_level",
                "Train/mean_reward", "Perf/total_fps"):
        assert tag in logged, tag


def test_resume_restores_everything_and_continues(trained_run):
    first, log_dir, _ = trained_run
    second = make_runner(log_dir, seed=1)
    assert second.current_learning_iteration == 0
    second.load(str(log_dir / "model_2.pt"))
    assert second.current_learning_iteration == 2
    for a, b in [(first.alg.actor, second.alg.actor), (first.alg.critic, second.alg.critic), (first.vae, second.vae)]:
        for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(x, y), name
    for name in ("optimizer", "history_encoder_optimizer", "estimator_optimizer"):
        a, b = getattr(first.alg, name).state_dict(), getattr(second.alg, name).state_dict()
        assert a["param_groups"][0]["lr"] == b["param_groups"][0]["lr"], name
        for key, s in a["state"].items():
            assert torch.equal(s["exp_avg"], b["state"][key]["exp_avg"]), name
    assert second.alg.learning_rate == first.alg.learning_rate
    assert second.vae_trainer.tau == first.vae_trainer.tau
    assert torch.equal(second.vae_trainer.holdout_mask, first.vae_trainer.holdout_mask)
    assert second.vae_trainer.optimizer.state_dict()["state"][0]["step"] == \
        first.vae_trainer.optimizer.state_dict()["state"][0]["step"]

    quietly(second.learn, 2)
    assert second.current_learning_iteration == 4
    assert ckpt.load_checkpoint(log_dir / "model_4.pt")["iter"] == 4
    logged = scalars(log_dir)
    assert set(logged["Loss/estimator"]) == {0, 1, 2, 3}  # iterations continue, none repeated


def test_stage2_loads_the_blind_agent_vae_and_tau(trained_run):
    runner, log_dir, _ = trained_run
    agent = ckpt.load_blind_agent(log_dir / "model_2.pt")
    assert agent.tau == runner.vae_trainer.tau and agent.tau_paper == 0.08 and agent.iteration == 2
    obs = runner.env.get_observations()
    runner.alg.actor.eval()
    torch.testing.assert_close(agent.actor.deploy_forward(obs), runner.alg.actor.deploy_forward(obs))
    torch.testing.assert_close(agent.critic(obs), runner.alg.critic(obs))
    torch.testing.assert_close(agent.vae.reconstruction_error(obs["heightmap"]),
                               runner.vae.reconstruction_error(obs["heightmap"]))
    assert not agent.vae.training and not any(p.requires_grad for p in agent.vae.parameters())


def test_stage2_blind_settings_load_into_a_fresh_roa_ppo(trained_run):
    from configs.train import train_cfg
    from mbc_rl.algorithms.roa_ppo import RoaPPO

    runner, log_dir, _ = trained_run
    cfg = train_cfg(stage=2).to_rsl_rl_dict()
    cfg["multi_gpu"] = None
    env = AgentActionObs(FakeLeggedEnv(num_envs=8))
    alg, _ = quietly(RoaPPO.construct_algorithm, env.get_observations(), env, cfg, "cpu")
    alg.load(ckpt.load_checkpoint(log_dir / "model_2.pt"), {"actor": True, "critic": True}, strict=True)
    for (name, x), (_, y) in zip(alg.actor.state_dict().items(), runner.alg.actor.state_dict().items()):
        assert torch.equal(x, y), name
    assert alg.learning_rate == 1e-5 and alg.schedule == "fixed" and alg.action_penalty_coef == 0.0
    assert alg.history_encoder_interval == 20 and alg.roa_reg_coef == pytest.approx(0.1)


def test_a_rollout_with_an_external_perceptive_action(trained_run):
    runner, _, _ = trained_run
    env: AgentActionObs = runner.env
    alg = runner.alg
    alg.begin_iteration(1)
    obs = env.get_observations()
    a_percep = torch.full((env.num_envs, env.num_actions), 0.3)
    obs["a_percep"] = a_percep  # the blind actor and the critic both read it
    with torch.inference_mode():
        a_blind = alg.act(obs)
        assert not torch.allclose(alg.transition.distribution_params[0], runner.alg.actor(env.get_observations()))
        next_obs, rewards, dones, extras = env.step(a_blind + a_percep, a_blind=a_blind)
        alg.process_env_step(next_obs, rewards, dones, extras)
    torch.testing.assert_close(env.env.last_actions, (a_blind + a_percep).clamp(-10, 10))
    kept = ~dones.bool()
    torch.testing.assert_close(next_obs["a_blind"][kept], a_blind[kept])
    assert torch.all(next_obs["a_percep"] == 0)  # the wrapper never invents a perceptive action
    alg.storage.clear()


def test_exported_policy_file_equals_eager(trained_run, tmp_path):
    runner, _, _ = trained_run
    torch.jit.script(runner.alg.get_policy().as_jit()).save(str(tmp_path / "policy.pt"))
    policy = torch.jit.load(str(tmp_path / "policy.pt"))
    obs = runner.env.get_observations()
    obs["a_percep"] = torch.randn_like(obs["a_percep"])
    actions = policy(obs["proprio"], obs["proprio_history"], obs["a_percep"])
    torch.testing.assert_close(actions, runner.alg.get_policy().deploy_forward(obs), rtol=1e-5, atol=1e-6)
    with pytest.raises(RuntimeError, match="load_controller"):  # deploy has one home: mbc_rl/controller.py
        runner.get_inference_policy()


# --- train.py on the real env (runs in CI: `make test`) --------------------------------------------------------
def test_train_py_stage1_on_the_real_env(tmp_path):
    base = [sys.executable, "train.py", "--task", "go2_mbc", "--stage", "1", "--num-envs", "8", "--device", "cpu",
            "--log-dir", str(tmp_path)]
    first = subprocess.run(base + ["--max-iterations", "2"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert sum(line.startswith("[it ") for line in first.stdout.splitlines()) == 2
    (run_dir,) = (tmp_path / "go2_mbc").iterdir()
    state = ckpt.load_checkpoint(run_dir / "model_2.pt")
    assert state["iter"] == 2 and math.isfinite(state["vae_tau"])
    assert list(run_dir.glob("events.out.tfevents.*"))

    resumed = subprocess.run(base + ["--max-iterations", "1", "--resume"], cwd=REPO, capture_output=True, text=True,
                             timeout=900)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert "resumed" in resumed.stdout and "[it 3/3]" in resumed.stdout
    assert ckpt.load_checkpoint(run_dir / "model_3.pt")["iter"] == 3


def test_the_runner_turns_tf32_matmuls_on_only_when_the_config_asks():
    matmul = torch.backends.cuda.matmul
    before = matmul.allow_tf32
    try:
        matmul.allow_tf32 = False
        assert stage1_blind().to_rsl_rl_dict()["tf32_matmul"] is True  # the training default
        make_runner(None)
        assert matmul.allow_tf32 is True
        matmul.allow_tf32 = False
        cfg = stage1_blind()
        cfg.runner.tf32_matmul = False
        with contextlib.redirect_stdout(io.StringIO()):
            RoaRunner(FakeLeggedEnv(num_envs=8), cfg.to_rsl_rl_dict("test"), device="cpu")
        assert matmul.allow_tf32 is False
    finally:
        matmul.allow_tf32 = before


def test_a_resume_puts_every_robot_back_on_its_terrain_level(tmp_path):
    from configs.terrain import TerrainCfg
    from envs.terrain import Terrain, TerrainCurriculum

    def runner_with_levels(seed: int):
        runner = make_runner(tmp_path / f"run{seed}", seed=seed)
        terrain = Terrain(TerrainCfg(mix={"slope": 1.0}, num_rows=10, num_cols=1, tile_size=2.0, border_size=1.0))
        runner.env.curriculum = TerrainCurriculum(terrain, runner.env.num_envs, "cpu", torch.Generator().manual_seed(seed))
        return runner

    first = runner_with_levels(0)
    first.env.curriculum.levels = torch.tensor([9, 8, 7, 6, 0, 1, 2, 3])  # what training left
    first.save(str(tmp_path / "model_5.pt"))
    second = runner_with_levels(1)
    assert not torch.equal(second.env.curriculum.levels, first.env.curriculum.levels)
    second.load(str(tmp_path / "model_5.pt"))  # --resume
    assert torch.equal(second.env.curriculum.levels, first.env.curriculum.levels)
    warm = runner_with_levels(2)
    drawn = warm.env.curriculum.levels.clone()
    warm.load(str(tmp_path / "model_5.pt"), load_cfg={"actor": True, "critic": True, "vae": True})  # --init-weights
    assert torch.equal(warm.env.curriculum.levels, drawn)  # weights only: the levels start afresh
