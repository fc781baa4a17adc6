"""scripts/discrete_stall.py: which feet face a box, how far, how wide, and the stall each pattern names."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.discrete_stall import classify, face_ahead, main, peak_lift  # noqa: E402


def strip_at_x1(xy: torch.Tensor) -> torch.Tensor:
    """A 0.15 m box from x = 1.0 to 1.2 m (a strip), the floor elsewhere."""
    return torch.where((xy[..., 0] >= 1.0) & (xy[..., 0] < 1.2), 0.15, 0.0)


def test_a_foot_before_the_strip_faces_it_one_on_top_does_not():
    # FL FR before the face (0.1 and 0.25 m), RL on top of the strip, RR 0.5 m back (beyond --ahead)
    feet = torch.tensor([[[0.9, 0.0], [0.75, 0.0], [1.1, 0.0], [0.5, 0.0]]])
    hit, dist, width, under = face_ahead(strip_at_x1, feet, face=0.05, ahead=0.3)
    assert hit.tolist() == [[True, True, False, False]]
    assert abs(dist[0, 0].item() - 0.1) < 0.011 and abs(dist[0, 1].item() - 0.25) < 0.011
    assert abs(width[0, 0].item() - 0.2) < 0.021  # the strip's width along x
    assert math.isnan(dist[0, 2].item()) and math.isnan(width[0, 3].item())
    assert under[0, 2].item() == pytest.approx(0.15)


def test_a_low_rise_is_not_a_face():
    feet = torch.tensor([[[0.9, 0.0]] * 4])
    hit, *_ = face_ahead(strip_at_x1, feet, face=0.2, ahead=0.3)
    assert not hit.any()


def test_stall_names():
    hit = torch.tensor([[1, 0, 0, 1], [0, 0, 1, 0], [0, 0, 0, 0]], dtype=torch.bool)
    assert classify(hit) == ["front", "hind", "other"]


def test_too_few_steps_is_named_before_the_env_is_built():
    with pytest.raises(SystemExit, match="stall window"):
        main(["--steps", "50"])


def test_peak_lift_is_each_robots_highest_gap_inside_its_own_window():
    lift = torch.zeros(6, 3, 4)
    lift[1, 0, 2] = 0.30  # robot 0, before its window
    lift[3, 0, 2] = 0.12
    lift[4, 2, 0] = 0.08  # robot 2
    lift[5, 2, 0] = 0.50  # robot 2, after its window
    peak = peak_lift(lift, start=torch.tensor([2, 2]), end=torch.tensor([4, 4]), robots=torch.tensor([0, 2]))
    torch.testing.assert_close(peak, torch.tensor([[0.0, 0.0, 0.12, 0.0], [0.08, 0.0, 0.0, 0.0]]))
