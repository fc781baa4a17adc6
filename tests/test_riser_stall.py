"""scripts/riser_stall.py: a foot's distance to the next riser and the tread it stands over."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.riser_stall import main, riser_gap, tread_index  # noqa: E402


def one_step_at_x1(xy: torch.Tensor) -> torch.Tensor:
    """Ground 0 before x = 1 m and 0.13 m from there on."""
    return torch.where(xy[..., 0] >= 1.0, 0.13, 0.0)


def test_the_gap_is_the_distance_to_the_face_and_none_on_top():
    feet = torch.tensor([[0.9, 0.0], [0.7, 2.0], [1.05, 0.0], [-0.5, 0.0]])
    gap = riser_gap(one_step_at_x1, feet, rise=0.13)
    assert abs(gap[0].item() - 0.1) < 0.006
    assert abs(gap[1].item() - 0.3) < 0.006
    assert math.isnan(gap[2].item())  # on the tread: no higher ground ahead
    assert math.isnan(gap[3].item())  # 1.5 m away: beyond the search


def test_tread_counts_risers_above_the_start():
    feet = torch.tensor([[[0.5, 0.0], [1.2, 0.0], [0.2, 0.0], [0.99, 0.0]]])
    assert tread_index(one_step_at_x1, feet, torch.zeros(1), rise=0.13).tolist() == [[0.0, 1.0, 0.0, 0.0]]


def test_a_bad_noise_std_is_named_before_the_env_is_built():
    with pytest.raises(SystemExit, match="'train' or a number"):
        main(["--noise-std", "lots"])

