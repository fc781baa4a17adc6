"""scripts/swap_blind_agent.py: the stage-1 actor replaces the stage-2 blind actor, and nothing else changes."""

import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import swap_blind_agent  # noqa: E402

STAGE1, STAGE2 = ROOT / "resources/policies/go2_mbc/stage1.pt", ROOT / "resources/policies/go2_mbc/stage2.pt"


def test_the_blind_actor_is_the_stage1_one_and_the_rest_is_stage2s(tmp_path):
    from mbc_rl.controller import load_controller

    from mbc_rl.checkpoint import load_checkpoint  # as the script reads them: the int8 critics as float32

    s1, s2 = (load_checkpoint(p) for p in (STAGE1, STAGE2))
    # a blind actor that stage 2 moved (the shipped stage2.pt's is stage1.pt's already: it was made by this script)
    s2["blind"]["actor_state_dict"] = {k: v + 0.01 for k, v in s2["blind"]["actor_state_dict"].items()}
    torch.save(s2, tmp_path / "stage2.pt")
    out = tmp_path / "swapped.pt"
    assert swap_blind_agent.main([str(tmp_path / "stage2.pt"), str(STAGE1), "--out", str(out)]) == 0
    swapped = torch.load(out, weights_only=False)
    for key, value in s1["actor_state_dict"].items():
        assert torch.equal(swapped["blind"]["actor_state_dict"][key], value)
    for key, value in s2["percep"]["actor_state_dict"].items():
        assert torch.equal(swapped["percep"]["actor_state_dict"][key], value)
    assert torch.equal(swapped["blind"]["critic_state_dict"]["mlp.0.weight"], s2["blind"]["critic_state_dict"]["mlp.0.weight"])
    assert swapped["blind_actor_from"] == {"path": str(STAGE1), "iter": s1["iter"]}
    assert load_controller(str(out), device="cpu") is not None  # play, eval and export read it
    import ship_policy  # the shipped file's manifest says where its blind actor came from

    ship_policy.main([str(out), "--stage", "2", "--card", "cpu", "--root", str(tmp_path / "policies")])
    manifest = json.loads((tmp_path / "policies" / "go2_mbc" / "manifest.json").read_text())
    assert manifest["stage2"]["blind_actor_from"] == {"path": str(STAGE1), "iter": s1["iter"]}


def test_files_in_the_wrong_order_or_layout_are_clear_errors(tmp_path):
    s1, s2 = (torch.load(p, weights_only=False) for p in (STAGE1, STAGE2))
    with pytest.raises(ValueError, match="not a stage-2 file"):
        swap_blind_agent.swap_blind_agent(s1, s2, "x")
    with pytest.raises(ValueError, match="not a stage-1 file"):
        swap_blind_agent.swap_blind_agent(s2, s2, "x")
    narrow = {**s1, "actor_state_dict": {**s1["actor_state_dict"], "mlp.0.weight": torch.zeros(3, 3)}}
    with pytest.raises(ValueError, match="differ in layout \\(mlp.0.weight\\)"):
        swap_blind_agent.swap_blind_agent(s2, narrow, "x")
    with pytest.raises(SystemExit):
        swap_blind_agent.main([str(tmp_path / "none.pt"), str(STAGE1), "--out", str(tmp_path / "o.pt")])
