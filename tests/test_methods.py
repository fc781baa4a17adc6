"""The comparison methods (`train.py --method`, mbc_rl/methods.py): every method trains 2 CPU iterations on a tiny real
env, exports (TorchScript matching the eager controller over two steps, ONNX, controller.json) and runs a protocol
step; RMA's phases hand over; the budget is MBC's; bad names and files are clear errors; `mbc_rl.eval --methods`
writes the comparison table that scripts/write_results.py includes; plot_runs draws the runs' curves with labels."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import train
from configs.methods import BUDGET
from mbc_rl import checkpoint as ckpt
from mbc_rl import export
from mbc_rl.controller import MbcController, PolicyController, load_controller
from mbc_rl.methods import METHODS, get_method
from mbc_rl.rollout import make_protocol_env, play_terrain, rollout

REPO = Path(__file__).resolve().parents[1]
TINY = {"terrain.num_rows": 2, "terrain.num_cols": 2, "terrain.border_size": 2.0}
TINY_ARGS = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]
FAST = ["--train-set", "runner.num_steps_per_env=4"]  # 4 envs x 4 steps: recurrent minibatches need 4 envs
# in order: the ablations need MBC's stage 1, RMA's phase 2 its phase 1
RUNS = [("mbc", 1), ("mbc", 2), ("mbc_no_reg", 2), ("mbc_no_vae", 2), ("mbc_no_pretrain", 2), ("mbc_kl_lr", 2),
        ("rma", 1), ("rma", 2), ("baseline", 1), ("mlith", 1), ("dual_history", 1)]
DEPLOYED = {name: max(get_method(name).stages) for name in METHODS}  # the stage each method deploys


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[tuple[str, int], Path]:
    """Every method's 2-iteration run (model_2.pt) in one log dir; one torch thread, as on the CI's 2 cores."""
    log_dir = tmp_path_factory.mktemp("methods")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = {}
    try:
        for method, stage in RUNS:
            with contextlib.redirect_stdout(io.StringIO()):
                run_dir = train.main(["--method", method, "--stage", str(stage), "--num-envs", "4", "--device", "cpu",
                                      "--log-dir", str(log_dir), "--max-iterations", "2", *TINY_ARGS, *FAST])
            out[method, stage] = run_dir / "model_2.pt"
    finally:
        torch.set_num_threads(threads)
    return out


@pytest.mark.parametrize("method", list(METHODS))
def test_each_method_trains_exports_and_runs_a_protocol_step(runs, method, tmp_path, one_thread):
    path = runs[method, DEPLOYED[method]]
    state = ckpt.load_checkpoint(path)
    assert state["iter"] == 2 and state["train_cfg"]["method"] == method
    controller = load_controller(path)
    assert isinstance(controller, MbcController if get_method(method).family == "mbc" else PolicyController)
    files = export.export_all(controller, tmp_path)
    meta = export.read_metadata(tmp_path)
    assert list(meta["inputs"]) == controller.deploy.input_names and files["onnx"].stat().st_size > 0
    scripted = torch.jit.load(str(files["torchscript"]))
    env = make_protocol_env("go2_mbc", 2, "cpu", play_terrain("stairs"), 2, drop_step=0,
                            overrides={**TINY, **controller.env_overrides})
    obs = env.get_observations()
    controller.begin(2)
    state_in = torch.zeros(2, controller.deploy.state_dim)
    for _ in range(2):  # the fed-back state (a_percep, a GRU's hidden state) carries over the same in both
        step = controller.act(obs)
        _, actions, state_in = scripted(obs["proprio"], obs["proprio_history"], obs["heightmap"], state_in)
        torch.testing.assert_close(actions, step.actions)
    traj = rollout(env, controller, 1, drop_step=0)  # one step of the perception-failure protocol
    assert traj.heightmap_absmax[1].eq(0).all() and torch.isfinite(traj.x).all()


def test_the_ablations_are_mbcs_stage2_switches(runs):
    cfgs = {m: ckpt.load_checkpoint(runs[m, 2])["train_cfg"] for m in ("mbc", "mbc_no_reg", "mbc_no_vae",
                                                                         "mbc_no_pretrain", "mbc_kl_lr")}
    assert cfgs["mbc"]["percep"]["algorithm"]["action_penalty_coef"] == 0.01 and cfgs["mbc"]["gate"]["mode"] == "vae"
    assert cfgs["mbc_no_reg"]["percep"]["algorithm"]["action_penalty_coef"] == 0.0
    assert cfgs["mbc_no_vae"]["gate"]["mode"] == "always"
    assert cfgs["mbc_no_pretrain"]["blind_init"] == "scratch" and cfgs["mbc"]["blind_init"] == "pretrained"
    assert cfgs["mbc_kl_lr"]["algorithm"]["schedule"] == cfgs["mbc_kl_lr"]["percep"]["algorithm"]["schedule"] == \
        "adaptive" != cfgs["mbc"]["algorithm"]["schedule"]
    assert {c["experiment_name"] for c in cfgs.values()} == {"go2_mbc_stage2", *(f"go2_{m}" for m in list(cfgs)[1:])}


def test_rma_phase2_starts_from_phase1_and_trains_only_the_adaptation_module(runs):
    phase1, phase2 = (ckpt.load_checkpoint(runs["rma", s])["actor_state_dict"] for s in (1, 2))
    policy = [k for k in phase1 if not k.startswith(("history_encoder.", "estimator."))]
    assert all(torch.equal(phase1[k], phase2[k]) for k in policy)  # loaded, then frozen
    assert any(not torch.equal(phase1[k], phase2[k]) for k in phase1 if k.startswith("history_encoder."))
    with pytest.raises(ValueError, match="--method rma --stage 2"):
        load_controller(runs["rma", 1])  # phase 1's adaptation module is untrained: not deployable


def test_mliths_gru_state_is_fed_back(runs):
    controller = load_controller(runs["mlith", 1])
    assert controller.deploy.state_dim == 256
    obs = make_protocol_env("go2_mbc", 2, "cpu", play_terrain("flat"), 2, overrides=TINY).get_observations()
    first = controller.act(obs).actions
    assert controller.last_state.abs().sum() > 0
    assert not torch.equal(controller.act(obs).actions, first)  # same observation, another hidden state


@pytest.mark.parametrize("method", [m for m in METHODS if get_method(m).family != "mbc"])
def test_a_rivals_exploration_noise_is_capped_at_its_initial_std(runs, method):
    """From scratch the Baseline's std grew 1.0 -> 5.3 on the GPU while its clipped reward paid 0: capped at 0.5."""
    state = ckpt.load_checkpoint(runs[method, 1])
    obs = ckpt.zero_obs(state["obs_shapes"], "cpu")  # as load_policy_controller builds a rival's actor
    actor = ckpt.build_actor(state["train_cfg"], obs, state["num_actions"], "cpu")
    assert actor.distribution.std_range[1] == 0.5
    with torch.no_grad():
        actor.distribution.std_param.fill_(5.0)  # where the uncapped parameter drifted
        actor(obs, stochastic_output=True)
    torch.testing.assert_close(actor.distribution.std, torch.full_like(actor.distribution.std, 0.5))
    cfg = get_method(method).train_cfg("go2_mbc", 1)
    cfg.actor.init_std = 0.8  # above the cap: a clear error, not a silently clamped start
    with pytest.raises(ValueError, match="actor.max_std"):
        cfg.to_rsl_rl_dict()


def test_every_method_trains_mbcs_budget():
    mbc = sum(get_method("mbc").train_cfg("go2_mbc", s).runner.max_iterations for s in (1, 2))
    assert mbc == BUDGET
    for name, method in METHODS.items():
        own = sum(method.train_cfg("go2_mbc", s).runner.max_iterations for s in method.stages)
        shared = get_method("mbc").train_cfg("go2_mbc", 1).runner.max_iterations if method.stages == (2,) and \
            get_method(name).train_cfg("go2_mbc", 2).blind_pretrained else 0  # an ablation's share of MBC's stage 1
        assert own + shared == BUDGET, name


def test_a_bad_method_or_stage_is_a_clear_error(capsys):
    for argv, message in [(["--method", "rma2"], "invalid choice: 'rma2' (choose from 'mbc', 'mbc_no_reg', 'rma'"),
                          (["--method", "mlith", "--stage", "2"], "--method mlith trains --stage 1, not 2"),
                          (["--method", "mbc_no_vae", "--stage", "1"], "python train.py --method mbc --stage 1")]:
        with pytest.raises(SystemExit):
            train.parse_args([*argv, "--device", "cpu"])
        assert message in capsys.readouterr().err
    with pytest.raises(ValueError, match="valid: mbc, mbc_no_reg, rma, mlith, dual_history, baseline"):
        get_method("rma2")


def test_the_methods_table_and_its_results_section(runs, tmp_path, one_thread, monkeypatch):
    from mbc_rl.eval import main as eval_main
    from scripts.write_results import write_results

    # every method ships a file now: one without (rma here) must still read "not trained"
    monkeypatch.setitem(METHODS, "rma", dataclasses.replace(METHODS["rma"], shipped="rma/not_shipped.pt"))
    with contextlib.redirect_stdout(io.StringIO()):
        result = eval_main(["--protocol", "perception-failure", "--methods", "all", "--checkpoints",
                            f"baseline={runs['baseline', 1]}", "--num-envs", "1", "--steps", "2", "--out",
                            str(tmp_path), *TINY_ARGS])
    rows = result["methods"]
    assert list(rows) == list(METHODS) and rows["mbc"]["checkpoint"].endswith("go2_mbc/stage2.pt")
    assert rows["rma"]["checkpoint"] is None and set(rows["baseline"]["layouts"]) == {"up", "down", "discrete"}
    md = (tmp_path / "methods_perception_failure.md").read_text()
    assert "| `rma` | RMA | - | not trained (0 %) | not trained (100 %) | not trained (81 %) | not trained (8.20) |" in md
    assert "RMA: its phase 2's" in md  # RMA's count is one phase's, not its whole training
    no_vae = next(line for line in md.splitlines() if line.startswith("| `mbc_no_vae` | - | "))  # no paper row
    shipped_iter = torch.load(rows["mbc_no_vae"]["checkpoint"], weights_only=False)["iter"]
    assert no_vae.startswith(f"| `mbc_no_vae` | - | {shipped_iter} | ") and no_vae.endswith(" (-) |")
    assert "not trained" not in no_vae
    baseline = next(line for line in md.splitlines() if line.startswith("| `baseline` | Baseline | "))
    assert "not trained" not in baseline and baseline.endswith(" (11.53) |")  # ours, then the paper's
    trained = torch.load(runs["baseline", 1], weights_only=False)["iter"]
    assert baseline.startswith(f"| `baseline` | Baseline | {trained} | ") and rows["baseline"]["iterations"] == trained
    with pytest.raises(SystemExit, match="--protocol perception-failure"):
        eval_main(["--protocol", "tough", "--methods", "all"])
    with pytest.raises(SystemExit, match="valid: mbc"):
        eval_main(["--protocol", "perception-failure", "--methods", "mbc,nope"])
    eval_dir = tmp_path / "eval"  # the two protocol JSONs RESULTS.md needs, from the tiniest runs
    with contextlib.redirect_stdout(io.StringIO()):
        eval_main(["--protocol", "perception-failure", "--random-init", "--num-envs", "1", "--steps", "2", "--out",
                   str(eval_dir), *TINY_ARGS])
        eval_main(["--protocol", "tough", "--random-init", "--trials", "1", "--envs-per-trial", "1", "--steps", "2",
                   "--out", str(eval_dir), *TINY_ARGS])
    with pytest.raises(SystemExit, match="--methods all"):
        write_results(eval_dir, [], [], tmp_path / "RESULTS.md", methods_table=tmp_path / "missing.md")
    text = write_results(eval_dir, [], [], tmp_path / "RESULTS.md", methods_table=tmp_path /
                         "methods_perception_failure.md")
    assert "\n## The comparison methods under perception failure" in text and "| `rma` | RMA |" in text


def test_plot_runs_draws_the_ablations_reward_curves_with_labels(runs, tmp_path):
    dirs = [str(runs[m, 2].parent) for m in ("mbc", "mbc_no_reg", "mbc_no_vae")]
    out = tmp_path / "ablations.png"
    done = subprocess.run([sys.executable, "scripts/plot_runs.py", *dirs, "--labels", "Ours", "w/o regularizer",
                           "w/o VAE", "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.stat().st_size > 0
