"""ROA actor and ROA-PPO: loss values by hand, gradient routing, the history-encoder cadence, export == eager."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
import torch

from configs.train import stage1_blind
from mbc_rl.algorithms.roa_ppo import (
    RoaPPO,
    action_penalty,
    estimator_loss,
    history_encoder_loss,
    linear_ramp,
    roa_regularizer,
)
from mbc_rl.algorithms.graphed_update import set_learning_rate
from mbc_rl.algorithms.ppo_base import fit_distribution
from mbc_rl.modules.roa_actor import RoaActor
from mbc_rl.agent_obs import AgentActionObs
from tests.fake_env import FakeLeggedEnv


def make_alg(num_envs: int = 8, seed: int = 0, **policy_overrides) -> tuple[RoaPPO, AgentActionObs, dict]:
    torch.manual_seed(seed)
    cfg = stage1_blind()
    for key, value in policy_overrides.items():
        setattr(cfg.policy, key, value)
    train_cfg = cfg.to_rsl_rl_dict()
    train_cfg["multi_gpu"] = None
    env = AgentActionObs(FakeLeggedEnv(num_envs=num_envs, seed=seed))
    with contextlib.redirect_stdout(io.StringIO()):
        alg = RoaPPO.construct_algorithm(env.get_observations(), env, train_cfg, "cpu")
    return alg, env, train_cfg


def rollout(alg: RoaPPO, env: AgentActionObs, it: int) -> None:
    """Fill the storage for iteration `it` as the runner does."""
    alg.begin_iteration(it)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            obs, rew, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)


def one_batch(alg: RoaPPO):
    return next(iter(alg.storage.mini_batch_generator(alg.num_mini_batches, 1)))


def param_groups(alg: RoaPPO) -> dict[str, list[torch.nn.Parameter]]:
    a = alg.actor
    return {
        "backbone": list(a.mlp.parameters()),
        "std": list(a.distribution.parameters()),
        "priv_encoder": list(a.priv_encoder.parameters()),
        "estimator": list(a.estimator.parameters()),
        "history_encoder": list(a.history_encoder.parameters()),
        "critic": list(alg.critic.parameters()),
    }


def grads_reached(alg: RoaPPO) -> set[str]:
    return {name for name, params in param_groups(alg).items()
            if any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)}


def zero_all_grads(alg: RoaPPO) -> None:
    for params in param_groups(alg).values():
        for p in params:
            p.grad = None


# --- the loss terms against hand-computed values -------------------------------------------------------------------
def test_roa_regularizer_and_history_loss_by_hand():
    z_priv = torch.tensor([[3.0, 4.0], [1.0, 1.0]])
    z_hist = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
    # ||(3,4)|| = 5, ||(0,-1)|| = 1 -> mean 3
    assert roa_regularizer(z_priv, z_hist).item() == pytest.approx(3.0)
    assert history_encoder_loss(z_priv, z_hist).item() == pytest.approx(3.0)


def test_estimator_loss_and_action_penalty_by_hand():
    v_hat = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    v_true = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert estimator_loss(v_hat, v_true).item() == pytest.approx((1 + 4 + 9 + 1) / 6)
    mu = torch.tensor([[1.0, 2.0], [3.0, 0.0]])
    assert action_penalty(mu, "sum").item() == pytest.approx((5 + 9) / 2)  # mean_i sum_j mu_ij^2
    assert action_penalty(mu).item() == pytest.approx((5 / 2 + 9 / 2) / 2)  # default: mean_i mean_j mu_ij^2
    with pytest.raises(ValueError, match="mean' or 'sum"):
        action_penalty(mu, "max")


def test_linear_ramp():
    assert linear_ramp(0, 2000, 3000, 0.0, 0.1) == 0.0
    assert linear_ramp(2000, 2000, 3000, 0.0, 0.1) == 0.0
    assert linear_ramp(3500, 2000, 3000, 0.0, 0.1) == pytest.approx(0.05)
    assert linear_ramp(9000, 2000, 3000, 0.0, 0.1) == pytest.approx(0.1)
    assert linear_ramp(5, 0, 0, 0.1, 0.1) == pytest.approx(0.1)


def test_stop_gradients_in_the_loss_terms():
    z_priv = torch.randn(4, 3, requires_grad=True)
    z_hist = torch.randn(4, 3, requires_grad=True)
    roa_regularizer(z_priv, z_hist).backward()
    assert z_priv.grad.abs().sum() > 0 and z_hist.grad is None
    z_priv.grad = None
    history_encoder_loss(z_priv, z_hist).backward()
    assert z_priv.grad is None and z_hist.grad.abs().sum() > 0


def test_ppo_loss_is_the_documented_sum():
    alg, env, _ = make_alg()
    alg.action_penalty_coef = 0.1  # the stage-1 table's value (ours is 0): the term must enter the sum
    rollout(alg, env, it=1)
    alg.begin_iteration(3500)  # ramp halfway: coef 0.05
    batch = one_batch(alg)
    losses = alg.ppo_losses(batch)
    expected = (losses["surrogate"] + 1.0 * losses["value"] - 0.01 * losses["entropy"]
                + 0.05 * losses["roa_reg"] + 0.1 * losses["action_penalty"])
    assert losses["total"].item() == pytest.approx(expected.item(), rel=1e-6)
    # The penalty is on the actor's mean action for this batch, the regularizer on its two latents
    with torch.no_grad():
        mu = alg.actor(batch.observations)
        z_priv = alg.actor.priv_latent(batch.observations)
        z_hist = alg.actor.history_latent(batch.observations)
    assert losses["action_penalty"].item() == pytest.approx(mu.pow(2).mean(-1).mean().item(), rel=1e-5)
    assert losses["roa_reg"].item() == pytest.approx((z_priv - z_hist).norm(dim=-1).mean().item(), rel=1e-5)


# --- gradient routing ----------------------------------------------------------------------------------------------
def test_gradients_reach_only_the_intended_parameters():
    alg, env, _ = make_alg()
    rollout(alg, env, it=1)
    alg.begin_iteration(6000)  # ROA coefficient at its end value
    batch = one_batch(alg)

    zero_all_grads(alg)
    alg.ppo_losses(batch)["total"].backward()
    assert grads_reached(alg) == {"backbone", "std", "priv_encoder", "critic"}

    zero_all_grads(alg)
    with alg.actor.use_history_latent():  # a policy loss while acting on z_hist still trains only the policy
        alg.actor(batch.observations, stochastic_output=True)
        alg.actor.get_output_log_prob(batch.actions).mean().backward()
    assert grads_reached(alg) == {"backbone", "std"}

    zero_all_grads(alg)
    alg.history_encoder_losses(batch).backward()
    assert grads_reached(alg) == {"history_encoder"}

    zero_all_grads(alg)
    alg.estimator_losses(batch).backward()
    assert grads_reached(alg) == {"estimator"}


def test_the_roa_regularizer_alone_trains_only_the_priv_encoder():
    alg, env, _ = make_alg()
    rollout(alg, env, it=1)
    obs = one_batch(alg).observations
    zero_all_grads(alg)
    with torch.no_grad():
        z_hist = alg.actor.history_latent(obs)
    roa_regularizer(alg.actor.priv_latent(obs), z_hist).backward()
    assert grads_reached(alg) == {"priv_encoder"}


def test_each_optimizer_holds_only_its_parameters():
    alg, _, _ = make_alg()
    groups = {name: {id(p) for p in params} for name, params in param_groups(alg).items()}
    ppo = {id(p) for g in alg.optimizer.param_groups for p in g["params"]}
    hist = {id(p) for g in alg.history_encoder_optimizer.param_groups for p in g["params"]}
    est = {id(p) for g in alg.estimator_optimizer.param_groups for p in g["params"]}
    assert ppo == groups["backbone"] | groups["std"] | groups["priv_encoder"] | groups["critic"]
    assert hist == groups["history_encoder"]
    assert est == groups["estimator"]
    assert alg.estimator_optimizer.param_groups[0]["lr"] == pytest.approx(1e-4)


# --- the 20-iteration cadence ------------------------------------------------------------------------------------
def test_history_encoder_iterations_are_every_twentieth():
    alg, _, _ = make_alg()
    flags = []
    for it in range(61):
        alg.begin_iteration(it)
        flags.append(alg.history_iteration)
    assert [it for it, f in enumerate(flags) if f] == [0, 20, 40, 60]


def test_rollouts_act_with_z_hist_only_on_history_iterations():
    alg, env, _ = make_alg()
    obs = env.get_observations()
    with torch.no_grad():
        priv_mean = alg.actor(obs)
        with alg.actor.use_history_latent():
            hist_mean = alg.actor(obs)
    assert not torch.allclose(priv_mean, hist_mean)
    for it, expected in [(20, hist_mean), (21, priv_mean), (40, hist_mean)]:
        alg.begin_iteration(it)
        with torch.inference_mode():
            alg.act(obs)
        torch.testing.assert_close(alg.transition.distribution_params[0], expected)
        alg.transition.clear()
    assert alg.actor.latent_source == "priv"  # the rollout switch does not leak into the update


def snapshot(alg: RoaPPO) -> dict[str, list[torch.Tensor]]:
    return {name: [p.detach().clone() for p in params] for name, params in param_groups(alg).items()}


def changed(before: dict, after: dict) -> set[str]:
    return {name for name in before if any(not torch.equal(a, b) for a, b in zip(before[name], after[name]))}


def test_updates_touch_the_right_networks_on_each_kind_of_iteration():
    alg, env, _ = make_alg()
    rollout(alg, env, it=20)
    before = snapshot(alg)
    losses = alg.update()
    assert changed(before, snapshot(alg)) == {"history_encoder", "estimator"}
    assert set(losses) == {"history_encoder", "estimator"}

    rollout(alg, env, it=21)
    before = snapshot(alg)
    losses = alg.update()
    assert changed(before, snapshot(alg)) == {"backbone", "std", "priv_encoder", "critic", "estimator"}
    assert set(losses) == {"surrogate", "value", "entropy", "roa_reg", "action_penalty", "estimator"}
    assert all(np.isfinite(v) for v in losses.values())


def test_the_estimator_trains_after_the_policy_pass_so_ppo_sees_only_its_own_kl():
    # v_hat is an actor input: an estimator step inside PPO's epochs would move the action distribution, and the
    # KL-adaptive rate would halve for a drift the policy's rate cannot undo (scripts/kl_probe.py)
    alg, env, _ = make_alg()
    alg.schedule = "fixed"
    rollout(alg, env, it=21)
    start = [p.detach().clone() for p in alg.actor.estimator.parameters()]
    kls, ppo_step = [], alg._ppo_step

    def spy(batch):
        assert all(torch.equal(a, b) for a, b in zip(start, alg.actor.estimator.parameters()))
        with torch.no_grad():  # the actor's KL from the rollout at this minibatch, before PPO's step
            fit_distribution(alg.actor, batch.observations)
            kls.append(alg.actor.get_kl_divergence(batch.old_distribution_params,
                                                   alg.actor.output_distribution_params).mean().item())
        return ppo_step(batch)

    alg._ppo_step = spy
    alg.learning_rate = 0.0  # PPO does not move: every KL it reads must be 0
    set_learning_rate(alg.optimizer, 0.0)
    alg.update()
    assert len(kls) == alg.num_learning_epochs * alg.num_mini_batches
    assert max(kls) < 1e-10
    assert not all(torch.equal(a, b) for a, b in zip(start, alg.actor.estimator.parameters()))  # it did train

def test_estimator_and_history_encoder_learn_their_targets():
    alg, env, _ = make_alg(num_envs=32)
    est, hist = [], []
    for it in range(0, 400, 20):  # history iterations only: fast, and both regressions run
        rollout(alg, env, it=it)
        losses = alg.update()
        est.append(losses["estimator"])
        hist.append(losses["history_encoder"])
    assert np.mean(est[-3:]) < 0.5 * np.mean(est[:3])
    assert np.mean(hist[-3:]) < 0.7 * np.mean(hist[:3])


# --- the actor's inputs ------------------------------------------------------------------------------------------
def test_actor_acts_on_v_hat_and_e_t_and_a_percep():
    alg, env, _ = make_alg()
    actor: RoaActor = alg.actor
    obs = env.get_observations()
    with torch.no_grad():
        base = actor(obs)
        other = obs.copy()
        other["privileged"] = obs["privileged"].clone()
        other["privileged"][:, :3] += 1.0  # the true velocity is never an actor input
        torch.testing.assert_close(actor(other), base)
        other["privileged"][:, 3:] += 1.0  # e_t is, through z_priv ...
        assert not torch.allclose(actor(other), base)
        with actor.use_history_latent():  # ... but not when acting on the history encoder
            torch.testing.assert_close(actor(other), actor.deploy_forward(obs))
        percep = obs.copy()
        percep["a_percep"] = torch.ones_like(obs["a_percep"])
        assert not torch.allclose(actor(percep), base)


# --- export ------------------------------------------------------------------------------------------------------
def deploy_inputs(obs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return obs["proprio"], obs["proprio_history"], obs["a_percep"]


@pytest.fixture
def trained_actor() -> tuple[RoaActor, object]:
    alg, env, _ = make_alg(obs_normalization=True)
    rollout(alg, env, it=1)
    alg.update()  # non-trivial normalizer statistics and weights
    obs = env.get_observations()
    obs["a_percep"] = torch.randn_like(obs["a_percep"])
    alg.actor.eval()
    return alg.actor, obs


def test_jit_export_equals_eager(trained_actor):
    actor, obs = trained_actor
    scripted = torch.jit.script(actor.as_jit())
    torch.testing.assert_close(scripted(*deploy_inputs(obs)), actor.deploy_forward(obs), rtol=1e-5, atol=1e-6)


def test_onnx_export_equals_eager(trained_actor, tmp_path):
    onnx_ref = pytest.importorskip("onnx.reference")
    actor, obs = trained_actor
    module = actor.as_onnx(verbose=False)
    path = tmp_path / "policy.onnx"
    with contextlib.redirect_stdout(io.StringIO()):
        torch.onnx.export(module, module.get_dummy_inputs(), str(path), input_names=module.input_names,
                          output_names=module.output_names, opset_version=18,
                          dynamic_shapes=({0: "batch"}, {0: "batch"}, {0: "batch"}))
    session = onnx_ref.ReferenceEvaluator(str(path))
    feeds = {name: t.numpy() for name, t in zip(module.input_names, deploy_inputs(obs))}
    (out,) = session.run(None, feeds)
    np.testing.assert_allclose(out, actor.deploy_forward(obs).numpy(), rtol=1e-4, atol=1e-5)


def test_export_takes_no_privileged_input(trained_actor):
    actor, obs = trained_actor
    module = actor.as_jit()
    assert module.input_names == ["proprio", "proprio_history", "a_percep"]
    names = {name.split(".")[0] for name, _ in module.named_parameters()}
    assert names == {"estimator", "history_encoder", "mlp"}  # no priv encoder in the deployed policy
