"""The paper's evaluation rules as pure functions of trajectories ([T + 1, N] tensors, index 0 = the spawn).

Failure ("Comparison" caption): roll or pitch beyond 1.3 rad, or stuck: "the robot's foot getting stuck and unable
to move forward", defined here as less than `min_progress` (0.1 m) of forward (x) progress over any window of
`window_s` (2 s) that lies inside the trajectory. A reset by the env (a simulator fault) also ends a robot's run and
counts as a failure. Only the first failure counts: afterwards the robot is masked out (its x frozen at its last
healthy sample), whatever the simulation does with it.
"""

from __future__ import annotations

import torch

TILT_LIMIT = 1.3  # rad, roll or pitch ("Comparison" caption)
STUCK_WINDOW_S = 2.0  # s
STUCK_MIN_PROGRESS = 0.1  # m of x progress within the window


def first_true(mask: torch.Tensor) -> torch.Tensor:
    """Index of the first True along dim 0 per column [N]; mask.shape[0] where a column has none."""
    steps = mask.shape[0]
    index = torch.arange(steps, device=mask.device).view(-1, *([1] * (mask.dim() - 1)))
    return torch.where(mask, index, steps).amin(dim=0)


def tilted(roll: torch.Tensor, pitch: torch.Tensor, limit: float = TILT_LIMIT) -> torch.Tensor:
    return (roll.abs() > limit) | (pitch.abs() > limit)


def stuck(x: torch.Tensor, window_steps: int, min_progress: float = STUCK_MIN_PROGRESS) -> torch.Tensor:
    """[T + 1, N] True at t when t >= window_steps and x[t] - x[t - window_steps] < min_progress."""
    out = torch.zeros_like(x, dtype=torch.bool)
    if window_steps < x.shape[0]:
        out[window_steps:] = (x[window_steps:] - x[:-window_steps]) < min_progress
    return out


def failure_step(roll: torch.Tensor, pitch: torch.Tensor, reset: torch.Tensor, x: torch.Tensor | None = None,
                 window_steps: int | None = None, collision: torch.Tensor | None = None,
                 tilt_limit: float = TILT_LIMIT, min_progress: float = STUCK_MIN_PROGRESS) -> torch.Tensor:
    """First failing index per robot [N] (T + 1 = never): tilt, a reset, and optionally stuck (x, window) and
    collision."""
    failed = tilted(roll, pitch, tilt_limit) | reset
    if x is not None and window_steps is not None:
        failed = failed | stuck(x, window_steps, min_progress)
    if collision is not None:
        failed = failed | collision
    return first_true(failed)


def healthy_until(values: torch.Tensor, fail: torch.Tensor) -> torch.Tensor:
    """values [T + 1, N] at each robot's last healthy index (fail - 1; the last index when it never failed)."""
    last = (fail - 1).clamp(min=0, max=values.shape[0] - 1)
    return values.gather(0, last.view(1, -1)).squeeze(0)


def x_displacement(x: torch.Tensor, fail: torch.Tensor) -> torch.Tensor:
    """Forward displacement [N] from the spawn to the last healthy sample."""
    return healthy_until(x, fail) - x[0]


def healthy_window(steps: int, fail: torch.Tensor, start: int) -> torch.Tensor:
    """[steps, N] bool: the samples from `start` up to (not including) each robot's first failure."""
    t = torch.arange(steps, device=fail.device).view(-1, 1)
    return (t >= start) & (t < fail.view(1, -1))


def foot_lift(clearance: torch.Tensor, fail: torch.Tensor, start: int) -> torch.Tensor:
    """[N] mean over the feet of each foot's highest clearance (m) over the samples from `start` (past the spawn's
    settling) to the first failure; NaN for a robot that failed before `start`."""
    healthy = healthy_window(clearance.shape[0], fail, start)
    peak = clearance.masked_fill(~healthy.unsqueeze(-1), float("-inf")).amax(dim=0).mean(dim=1)
    return torch.where(healthy.any(dim=0), peak, torch.nan)


def healthy_share(event: torch.Tensor, fail: torch.Tensor, start: int) -> torch.Tensor:
    """[N] share of the samples from `start` to the first failure at which `event` [T + 1, N] is True; NaN for a
    robot that failed before `start`."""
    healthy = healthy_window(event.shape[0], fail, start)
    share = (event & healthy).sum(dim=0) / healthy.sum(dim=0).clamp(min=1)
    return torch.where(healthy.any(dim=0), share, torch.nan)


def reached_before_failure(progress: torch.Tensor, target: float, fail: torch.Tensor) -> torch.Tensor:
    """[N] bool: progress [T + 1, N] reached `target` at an index before the first failure."""
    return first_true(progress >= target) < fail


def window_steps(dt: float, window_s: float = STUCK_WINDOW_S) -> int:
    return int(round(window_s / dt))


def perception_failure_metrics(x: torch.Tensor, roll: torch.Tensor, pitch: torch.Tensor, reset: torch.Tensor,
                               dt: float, window_s: float = STUCK_WINDOW_S,
                               min_progress: float = STUCK_MIN_PROGRESS) -> dict[str, torch.Tensor]:
    """The comparison protocol per robot: success (no failure in the whole run), x displacement up to the first
    failure (MXD is its mean), and the failure index and cause."""
    w = window_steps(dt, window_s)
    tilt, stall = first_true(tilted(roll, pitch)), first_true(stuck(x, w, min_progress))
    fault = first_true(reset)
    fail = torch.minimum(torch.minimum(tilt, stall), fault)
    never = x.shape[0]
    cause = torch.where(fail == never, 0, torch.where(fail == fault, 3, torch.where(fail == tilt, 1, 2)))
    return {"success": fail == never, "x_displacement": x_displacement(x, fail), "fail_step": fail,
            "cause": cause}  # cause: 0 none, 1 tilt, 2 stuck, 3 reset (fault)


FAILURE_CAUSES = ("none", "tilt", "stuck", "fault")


TOUGH_OUTCOMES = ("success", "tilt", "collision", "fault", "short")  # short: healthy, but not there in time


def tough_outcome(progress: torch.Tensor, target: float, roll: torch.Tensor, pitch: torch.Tensor,
                  reset: torch.Tensor, collision: torch.Tensor | None = None) -> torch.Tensor:
    """Tough-terrain result per robot [N], an index into TOUGH_OUTCOMES: success when `progress` (x from the tile
    centre) reached `target` before any fall, reset or (pillars) body collision; else what ended it first (a reset
    before a tilt before a collision at one step), or "short" when nothing did and the run ran out first."""
    tilt, fault = first_true(tilted(roll, pitch)), first_true(reset)
    hit = first_true(collision) if collision is not None else torch.full_like(tilt, progress.shape[0])
    fail = torch.minimum(torch.minimum(tilt, fault), hit)
    cause = torch.where(fail == fault, 3, torch.where(fail == tilt, 1, 2))
    ended = torch.where(fail == progress.shape[0], 4, cause)  # why a robot that missed the target missed it
    return torch.where(reached_before_failure(progress, target, fail), 0, ended)


def tough_success(progress: torch.Tensor, target: float, roll: torch.Tensor, pitch: torch.Tensor,
                  reset: torch.Tensor, collision: torch.Tensor | None = None) -> torch.Tensor:
    """Tough-terrain success per robot [N] (`tough_outcome` 0)."""
    return tough_outcome(progress, target, roll, pitch, reset, collision) == 0


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a success rate over n robots: the error bar the robot count alone puts on
    it (49 of 64 robots: 65-85 %; 206 of 256: 75-85 %). Wilson, not the normal approximation, so it stays inside
    [0, 1] at 0 % and 100 %."""
    if n <= 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n and n > 0, got {successes} of {n}")
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * (p * (1 - p) / n + z2 / (4 * n * n)) ** 0.5 / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def trial_rates(success: torch.Tensor, trials: int) -> torch.Tensor:
    """Success rate of each trial [trials]; robot i belongs to trial i % trials (every trial spans all columns)."""
    n = success.shape[0]
    if n % trials != 0:
        raise ValueError(f"{n} robots do not split into {trials} equal trials")
    return success.float().view(n // trials, trials).mean(dim=0)
