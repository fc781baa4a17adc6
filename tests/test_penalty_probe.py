"""scripts/penalty_probe.py: the action penalty's pull on the mean actions, beside the surrogate's."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from scripts.penalty_probe import JOINTS, probe  # noqa: E402


def test_the_penalty_always_pulls_toward_the_default_pose_by_its_own_formula(one_thread):
    out = probe("resources/policies/go2_mbc/stage1.pt", num_envs=4, warmup=0, seed=0, env_set=[])
    c = out["action_penalty_coef"]
    assert out["minibatches"] == 20 and c > 0.0
    for joint in JOINTS:
        pull, rms = out["penalty_pull_toward_default"][joint], out["rms_mean_action"][joint]
        # d/dmu of c x mean_j mu_j^2 is c x 2 mu / 12 per sample: along sign(mu) c / 6 x |mu| > 0, at most c / 6 x RMS
        assert 0.0 < pull <= c / 6.0 * rms + 1e-6
        assert out["surrogate_pull_standard_error"][joint] > 0.0
    assert out["grad_norm_penalty"] > 0.0 and out["grad_norm_surrogate"] > 0.0 and -1.0 <= out["cosine"] <= 1.0
