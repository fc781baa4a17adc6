"""mbc_rl/obs_layout.py is the env's observation contract without the simulator: its constants are the env's, and the
networks, algorithms, runners, controller and training configs import no simulator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mbc_rl import obs_layout

REPO = Path(__file__).resolve().parents[1]


def test_the_layout_is_the_envs():
    """The env reads its slices from obs_layout; what it writes must fit them."""
    import envs
    from envs.randomization import NUM_ENV_PARAMS

    assert obs_layout.NUM_ENV_PARAMS == NUM_ENV_PARAMS  # the randomizer's e_t
    obs = envs.make_env("go2_flat", num_envs=2, device="cpu").get_observations()
    assert obs[obs_layout.PROPRIO].shape[-1] == obs_layout.PROPRIO_DIM
    assert obs[obs_layout.PRIVILEGED].shape[-1] == obs_layout.PRIV_ENV.stop
    assert obs[obs_layout.HISTORY].shape[-1] % obs_layout.PROPRIO_DIM == 0


def test_the_learners_import_no_simulator():
    code = ("import sys, configs.train, mbc_rl.modules, mbc_rl.algorithms, mbc_rl.runners, mbc_rl.controller; "
            "print(sorted(m for m in ('envs', 'warp', 'mujoco', 'mujoco_warp') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
