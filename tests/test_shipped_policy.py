"""The weights we ship under resources/policies/go2_mbc load as the checkpoints they came from."""

import json
from pathlib import Path

import pytest
import torch

from mbc_rl.checkpoint import load_blind_agent, load_checkpoint

DEST = Path("resources/policies/go2_mbc")


def test_shipped_stage1_loads_and_matches_its_manifest():
    entry = json.loads((DEST / "manifest.json").read_text())["stage1"]
    path = DEST / entry["file"]
    state = torch.load(path, map_location="cpu", weights_only=False)
    assert not [k for k in state if "optimizer" in k], "shipped files carry weights only"
    assert path.stat().st_size == entry["size_bytes"] and state["iter"] == entry["iterations"]
    agent = load_blind_agent(path)
    assert agent.tau == pytest.approx(entry["tau"]) and agent.iteration == entry["iterations"]
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in agent.actor.parameters())
    obs = {k: torch.zeros(3, *s) for k, s in state["obs_shapes"].items()}
    from tensordict import TensorDict

    actions = agent.actor(TensorDict(obs, batch_size=[3]))
    assert actions.shape == (3, 12) and torch.isfinite(actions).all()


def train_one_iteration_from_shipped(tmp_path, stage: int, num_cols: int, num_envs: int,
                                     extra: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """train.py --init-weights <shipped stage-k file> for one iteration on a tiny terrain: (shipped, new checkpoint)."""
    import subprocess
    import sys

    tiny = ["--set", "terrain.num_rows=2", "--set", f"terrain.num_cols={num_cols}", "--set", "terrain.tile_size=4.0",
            "--set", "terrain.border_size=2.0", "--set", "terrain.platform_size=1.5"]
    shipped = DEST / json.loads((DEST / "manifest.json").read_text())[f"stage{stage}"]["file"]
    cmd = [sys.executable, "train.py", "--task", "go2_mbc", "--stage", str(stage), "--num-envs", str(num_envs),
           "--device", "cpu", "--max-iterations", "1", "--log-dir", str(tmp_path), "--init-weights", str(shipped),
           *tiny, *extra]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    experiment = "go2_mbc" if stage == 1 else "go2_mbc_stage2"
    (ckpt,) = sorted(tmp_path.glob(f"{experiment}/*/model_*.pt"))
    return load_checkpoint(shipped, map_location="cpu"), load_checkpoint(ckpt, map_location="cpu")


def test_train_py_init_weights_starts_from_the_shipped_stage1(tmp_path):
    start, state = train_one_iteration_from_shipped(tmp_path, stage=1, num_cols=4, num_envs=4)
    assert state["iter"] == start["iter"] + 1  # the iteration count (ROA ramp, cadence) carries on
    # iteration 160 is a history-encoder iteration: PPO leaves the backbone as shipped
    key = next(k for k in start["actor_state_dict"] if k.startswith("mlp.") and k.endswith("weight"))
    torch.testing.assert_close(state["actor_state_dict"][key], start["actor_state_dict"][key].float())


def test_train_py_init_weights_goes_on_from_the_shipped_stage2(tmp_path):
    # with percep_policy.restart_std the perceptive agent explores at the run's init_std (0.4), not the file's 0.25
    noise = ("--train-set", "percep_policy.max_std=0.4", "--train-set", "percep_policy.init_std=0.4",
             "--train-set", "percep_policy.restart_std=True")
    start, state = train_one_iteration_from_shipped(tmp_path, stage=2, num_cols=7, num_envs=8, extra=noise)
    assert state["iter"] == start["iter"] + 1 and state["tau"] == pytest.approx(start["tau"])
    for key, value in start["vae_state_dict"].items():  # the gate's VAE stays frozen
        torch.testing.assert_close(state["vae_state_dict"][key], value.float())
    std = "distribution.std_param"
    assert start["percep"]["actor_state_dict"][std].float().max() < 0.26
    torch.testing.assert_close(state["percep"]["actor_state_dict"][std], torch.full((12,), 0.4), atol=0.01, rtol=0.0)
    # one update of fresh optimizers moves each weight (but the restarted std) by about lr x steps: far less than a new
    # init's spread
    for agent in ("blind", "percep"):
        for part in ("actor_state_dict", "critic_state_dict"):
            for key, value in start[agent][part].items():
                if not (agent == "percep" and key == std):
                    torch.testing.assert_close(state[agent][part][key], value.float(), atol=0.02, rtol=0.0)


@pytest.mark.parametrize("extra, message", [
    (["--stage", "2", "--init-weights", str(DEST / "stage1.pt")], "--stage1-checkpoint"),  # a stage-1 file
    (["--stage", "1", "--init-weights", str(DEST / "stage2.pt")], "--stage 2 --init-weights"),  # a stage-2 file
    (["--stage", "2", "--init-weights", "nowhere/stage2.pt"], "no such file"),
    (["--stage", "2", "--resume", "--init-weights", str(DEST / "stage2.pt")], "drop --resume"),
])
def test_train_py_init_weights_bad_input_is_a_clear_error(extra, message, capsys, tmp_path):
    import train

    with pytest.raises(SystemExit) as exit_info:
        train.main(["--task", "go2_mbc", "--device", "cpu", "--log-dir", str(tmp_path), *extra])
    assert message in str(exit_info.value) + capsys.readouterr().err


def test_every_shipped_comparison_method_loads_and_matches_its_manifest():
    from mbc_rl.controller import load_controller
    from mbc_rl.methods import METHODS

    shipped = {name: m.shipped_checkpoint() for name, m in METHODS.items() if m.shipped_checkpoint().is_file()}
    assert "mbc" in shipped and "mbc_no_reg" in shipped  # what resources/policies holds today
    for name, path in shipped.items():
        entry = json.loads((path.parent / "manifest.json").read_text())[f"stage{METHODS[name].stages[-1]}"]
        state = torch.load(path, map_location="cpu", weights_only=False)
        assert path.stat().st_size == entry["size_bytes"] and state["iter"] == entry["iterations"], name
        assert state["train_cfg"].get("method", "mbc") == name, name  # each file is its own method's run
        assert load_controller(path, device="cpu") is not None
