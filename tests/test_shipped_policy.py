"""The weights we ship under resources/policies/go2_mbc load as the checkpoints they came from."""

import json
from pathlib import Path

import pytest
import torch

from mbc_rl.checkpoint import load_blind_agent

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
