"""The training probe: `Timed` proxies around a runner's env, agents, gate, VAE trainer and logger for one `learn()`
call, and the throughput, time split and audit summary of its iterations."""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import torch

from mbc_rl.bench.sync_audit import SyncAudit, host_costs
from mbc_rl.bench.timing import CallTimer, Timed, sync

SPLIT_ORDER = ("env_step", "act", "gate", "storage", "logger", "check_nan", "returns", "vae_update", "update", "other")
COARSE = {"simulation": ("env_step",), "inference": ("act", "gate"), "learning": ("returns", "vae_update", "update"),
          "other": ("storage", "logger", "check_nan", "other")}


class TrainingProbe:
    """Wraps a runner's env, agents, gate, VAE trainer and logger in `Timed` proxies for one `learn()` call.

    Iterations in order: `warmup` (not recorded), `timed` (a sync at the iteration's start, collection end and end:
    throughput and host-side call time), `profiled` (a sync around every timed call: the time split), `audit`
    (SyncAudit active from begin_iteration to logger.log). Iteration time = begin_iteration -> logger.log; the log
    call (TensorBoard) and checkpoint saves fall outside it and are reported apart.
    """

    def __init__(self, runner, device: torch.device, warmup: int, timed: int, profiled: int, audit: bool) -> None:
        self.runner, self.device = runner, device
        self.phases = ["warmup"] * warmup + ["timed"] * timed + ["profiled"] * profiled + ["audit"] * int(audit)
        self.timer = CallTimer(device)
        self.records: list[dict] = []
        self.log_seconds: list[float] = []
        self.audit: SyncAudit | None = None
        self.audit_report: dict | None = None
        self.host: dict[str, float] | None = None
        self._index = -1
        self._phase = "warmup"
        self._start = self._collection_end = 0.0
        self._saved: dict[str, Any] = {}
        self._patched: list[tuple[Any, str, Any]] = []
        self._warp_counting = None

    @property
    def num_iterations(self) -> int:
        return len(self.phases)

    # handlers
    def _timed(self, category: str) -> Callable:
        return lambda fn, *args, **kwargs: self.timer.run(category, fn, args, kwargs)

    def _begin_iteration(self, fn, *args, **kwargs):
        self._index += 1
        self._phase = self.phases[self._index] if self._index < len(self.phases) else "warmup"
        self.timer.reset()
        self.timer.profile = self._phase == "profiled"
        self._collection_end = 0.0
        if self._phase == "audit":
            self.audit = SyncAudit(self.device)
            self.timer.audit = self.audit
            self._warp_counting = self.audit.counting_warp_launches()
            self._warp_counting.__enter__()
            self.audit.__enter__()
        sync(self.device)
        self._start = time.perf_counter()
        return fn(*args, **kwargs)

    def _compute_returns(self, fn, *args, **kwargs):
        if not self._collection_end:  # the first agent's returns end the collection
            sync(self.device)
            self._collection_end = time.perf_counter()
            if self.audit is not None:
                self.audit.phase = "learning"
        return self.timer.run("returns", fn, args, kwargs)

    def _log(self, fn, *args, **kwargs):
        sync(self.device)
        end = time.perf_counter()
        if self.audit is not None:
            self.audit.__exit__(None, None, None)
            self._warp_counting.__exit__(None, None, None)
            self.audit_report = self.audit.report(self.runner.cfg["num_steps_per_env"])
            self.timer.audit = self.audit = None
            self.host = host_costs(self.runner, self.device)
        if self._phase in ("timed", "profiled"):
            self.records.append({"phase": self._phase, "total_s": end - self._start,
                                 "collection_s": self._collection_end - self._start, "calls": dict(self.timer.seconds)})
        self.timer.profile = False
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        sync(self.device)
        if self._phase != "warmup":
            self.log_seconds.append(time.perf_counter() - start)
        return out

    # install / remove
    def install(self) -> None:
        r, t = self.runner, self._timed
        agent = {"act": t("act"), "process_env_step": t("storage"), "compute_returns": self._compute_returns,
                 "update": t("update")}
        self._saved = {"env": r.env, "alg": r.alg, "logger": r.logger, "vae_trainer": r.vae_trainer}
        r.env = Timed(r.env, {"step": t("env_step")})
        r.alg = Timed(r.alg, {**agent, "begin_iteration": self._begin_iteration})
        r.logger = Timed(r.logger, {"process_env_step": t("logger"), "log": self._log})
        r.vae_trainer = Timed(r.vae_trainer, {"update": t("vae_update")})
        for name in ("percep_alg", "gate", "gate_stats"):
            if hasattr(r, name):
                self._saved[name] = getattr(r, name)
        if "percep_alg" in self._saved:
            r.percep_alg = Timed(r.percep_alg, agent)
        if "gate" in self._saved:
            r.gate = Timed(r.gate, {"__call__": t("gate")})
        if "gate_stats" in self._saved:
            r.gate_stats = Timed(r.gate_stats, {"add": t("gate")})
        # rsl-rl's check_nan, as the runner modules imported it
        from mbc_rl.runners import multi_agent_runner, roa_runner
        for module in (roa_runner, multi_agent_runner):
            original = getattr(module, "check_nan", None)
            if original is not None:
                self._patched.append((module, "check_nan", original))
                setattr(module, "check_nan", lambda *a, _f=original, **k: self.timer.run("check_nan", _f, a, k))

    def remove(self) -> None:
        if self.audit is not None:  # learn() raised inside the audit iteration: leave no mode or patch behind
            self.audit.__exit__(None, None, None)
            self._warp_counting.__exit__(None, None, None)
            self.timer.audit = self.audit = None
        for name, value in self._saved.items():
            setattr(self.runner, name, value)
        for module, name, original in self._patched:
            setattr(module, name, original)
        self._saved, self._patched = {}, []

    # results
    def summary(self, steps_per_iteration: int) -> dict:
        timed = [r for r in self.records if r["phase"] == "timed"]
        profiled = [r for r in self.records if r["phase"] == "profiled"]
        out: dict[str, Any] = {}
        if timed:
            it_s = statistics.mean(r["total_s"] for r in timed)
            col_s = statistics.mean(r["collection_s"] for r in timed)
            out.update(iteration_s=round(it_s, 4), train_steps_per_s=round(steps_per_iteration / it_s, 1),
                       collection_steps_per_s=round(steps_per_iteration / col_s, 1),
                       collection_fraction=round(col_s / it_s, 4),
                       host_call_s_per_iteration=_mean_calls(timed))
        if profiled:
            it_s = statistics.mean(r["total_s"] for r in profiled)
            calls = _mean_calls(profiled)
            split = {k: calls[k] / it_s for k in SPLIT_ORDER if k in calls}
            split["other"] = max(0.0, 1.0 - sum(split.values()))
            total = sum(split.values())
            split = {k: round(v / total, 4) for k, v in split.items()}  # exclusive times: sums to 1 up to rounding
            out.update(profiled_iteration_s=round(it_s, 4),
                       profiled_train_steps_per_s=round(steps_per_iteration / it_s, 1),
                       split=split,
                       split_coarse={k: round(sum(split.get(c, 0.0) for c in cats), 4) for k, cats in COARSE.items()},
                       split_s_per_iteration={k: round(calls.get(k, 0.0), 4) for k in split if k != "other"})
        if self.log_seconds:
            out["log_s_per_iteration"] = round(statistics.mean(self.log_seconds), 4)
        if self.audit_report is not None:
            out["hot_path"] = {**self.audit_report, "host_costs": self.host}
        return out


def _mean_calls(records: list[dict]) -> dict[str, float]:
    keys = sorted({k for r in records for k in r["calls"]}, key=lambda k: SPLIT_ORDER.index(k) if k in SPLIT_ORDER
                  else len(SPLIT_ORDER))
    return {k: round(statistics.mean(r["calls"].get(k, 0.0) for r in records), 5) for k in keys}
