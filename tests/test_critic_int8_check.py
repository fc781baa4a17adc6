"""scripts/critic_int8_check.py: the critics it builds are the file's, and the same file gives no difference."""

import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import critic_int8_check  # noqa: E402
from mbc_rl.checkpoint import load_checkpoint  # noqa: E402

STAGE2 = ROOT / "resources/policies/go2_mbc/stage2.pt"


def test_the_critics_load_the_files_weights():
    state = load_checkpoint(STAGE2)
    nets = critic_int8_check.critics(state)
    for agent in ("blind", "percep"):
        mine = nets[agent].state_dict()
        assert all(torch.equal(mine[k], w.float()) for k, w in state[agent]["critic_state_dict"].items())


def test_a_file_against_itself_differs_by_nothing_and_a_moved_critic_does(tmp_path, capsys):
    state = load_checkpoint(STAGE2)
    moved = {**state, "percep": {**state["percep"], "critic_state_dict": {
        k: v + 0.01 if k.endswith("bias") else v for k, v in state["percep"]["critic_state_dict"].items()}}}
    torch.save(moved, tmp_path / "moved.pt")
    critic_int8_check.main([str(STAGE2), str(tmp_path / "moved.pt"), "--terrains", "stairs", "--num-envs", "2",
                            "--steps", "3"])
    report = json.loads(capsys.readouterr().out)
    assert report["stairs/blind"]["states"] == 6 and report["stairs/blind"]["abs_diff_max"] == 0.0
    assert report["stairs/percep"]["abs_diff_mean"] > 0.0
