"""The PD law of controller.json ('pd.law') with the action delay ('action_delay.rule'), batched over robots."""

from __future__ import annotations

import numpy as np


def pd_torque(q: np.ndarray, qd: np.ndarray, target: np.ndarray, kp, kd, limits: np.ndarray,
              strength=1.0) -> np.ndarray:
    """[N, J]: clip(strength (kp (target - q) - kd qd), +-limits) (strength, kp, kd: scalars or [N, J])."""
    return np.clip(strength * (kp * (target - q) - kd * qd), -limits, limits)


def delayed_target(target_prev: np.ndarray, target_new: np.ndarray, delay_steps: np.ndarray, substep: int) -> np.ndarray:
    """[N, J]: the first delay_steps[i] physics steps of a policy step still track the previous target."""
    return np.where((substep < delay_steps)[:, None], target_prev, target_new)
