"""configs/overrides.py: the `--set` / `--train-set` values land typed, and mistakes are named."""

from __future__ import annotations

import pytest

from configs.overrides import apply_overrides, parse_set_args
from configs.train import train_cfg


@pytest.mark.parametrize("text, expected", [("true", True), ("False", False), ("false", False), ("0", False),
                                            ("on", True), ("NO", False)])
def test_bool_fields_take_the_usual_spellings(text, expected):
    cfg = apply_overrides(train_cfg(stage=2), parse_set_args([f"runner.cuda_graph_update={text}"]))
    assert cfg.runner.cuda_graph_update is expected


def test_a_bool_field_refuses_anything_else():
    with pytest.raises(ValueError, match="runner.tf32_matmul=false"):
        apply_overrides(train_cfg(stage=2), {"runner.tf32_matmul": "maybe"})


def test_numbers_and_typos():
    cfg = apply_overrides(train_cfg(stage=2), parse_set_args(["percep_policy.max_std=1", "runner.save_interval=7"]))
    assert cfg.percep_policy.max_std == 1.0 and isinstance(cfg.percep_policy.max_std, float)
    assert cfg.runner.save_interval == 7
    with pytest.raises(KeyError, match="valid: .*max_std"):
        apply_overrides(train_cfg(stage=2), {"percep_policy.max_sdt": "0.3"})


def test_a_perceptive_noise_start_above_its_cap_is_a_clear_error():
    cfg = apply_overrides(train_cfg(stage=2), {"percep_policy.init_std": 0.5})
    with pytest.raises(ValueError, match="percep_policy.max_std=0.5"):
        cfg.to_rsl_rl_dict()
    apply_overrides(cfg, {"percep_policy.max_std": 0.5})
    assert cfg.to_rsl_rl_dict()["percep"]["actor"]["distribution_cfg"]["std_range"] == [0.0, 0.5]
