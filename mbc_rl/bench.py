"""One command, one process: physics, env and training throughput, the time split, GPU memory and the host syncs of
the rollout hot path. Prints one JSON object, then Markdown tables (docs/DESIGN.md, "Benchmarks").

    python -m mbc_rl.bench --device cuda --out bench.json          # the full bench
    python -m mbc_rl.bench --quick --device cpu --out bench.json   # CI size (tests/test_bench.py)
    python -m mbc_rl.bench --device cuda --tasks --train-stages 2  # only stage-2 training (makes its own stage-1 run)

Sections (each env is built, measured and freed before the next):
- env: for each task (go2_flat; go2_mbc on the stage-2 terrain with height-map noise and randomization on) and
  each world count: `env.step()` rate with random actions, and raw `mujoco_warp.step` on the same model and data
  (graph-captured on CUDA, envs.bench.raw_physics_rate); ratio = env steps/s / (physics steps/s / decimation).
- train: stage 1 (RoaRunner) and stage 2 (MultiAgentRunner, from a stage-1 checkpoint made by the stage-1 case in
  a temporary log dir) running their own `learn()`: a warm-up iteration, `--iterations` timed ones (one device sync
  at each iteration boundary), `--profile-iterations` profiled ones (a sync around every timed call, for the split),
  and one audit iteration (host-sync and op counts per call site). Proxies around env, alg, logger, gate and VAE
  trainer do the timing; the runners are not modified.
- memory: torch's peak allocation plus warp's memory-pool use per case (None on CPU).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import gc
import importlib.metadata
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import torch
import warp as wp
from torch.utils._python_dispatch import TorchDispatchMode

REPO = Path(__file__).resolve().parents[1]
QUICK_TERRAIN = {"terrain.num_rows": 2, "terrain.num_cols": 4, "terrain.tile_size": 4.0, "terrain.border_size": 2.0,
                 "terrain.platform_size": 1.5}
# The stage-2 env as train.py builds it: height-map noise on (randomization and the height map are on by default).
STAGE2_ENV = {"heightmap_noise.enabled": True}
SPLIT_ORDER = ("env_step", "act", "gate", "storage", "logger", "check_nan", "returns", "vae_update", "update", "other")
COARSE = {"simulation": ("env_step",), "inference": ("act", "gate"), "learning": ("returns", "vae_update", "update"),
          "other": ("storage", "logger", "check_nan", "other")}
TARGET_ENV_RATIO = 0.75
TARGET_STAGE2_STEPS = 150_000.0
TARGET_MEMORY_GB = 20.0
GB = 1e9


def log(message: str) -> None:
    print(f"[bench] {message}", file=sys.stderr, flush=True)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)  # device-wide: also waits for warp's stream


# --- memory ----------------------------------------------------------------------------------------------------------
def _warp_device(device: torch.device):
    return wp.get_device(f"cuda:{device.index or 0}") if device.type == "cuda" else None


def _warp_pool_bytes(device: torch.device) -> int | None:
    wdev = _warp_device(device)
    if wdev is None or not wp.is_mempool_enabled(wdev):
        return None
    return int(wp.get_mempool_used_mem_current(wdev))


class MemoryProbe:
    """Per case: torch's peak allocation (reset at the start) plus the warp memory-pool bytes the case added."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.warp_start: int | None = None

    def start(self) -> None:
        gc.collect()
        if self.device.type != "cuda":
            return
        sync(self.device)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(self.device)
        self.warp_start = _warp_pool_bytes(self.device)

    def read(self) -> dict[str, float | None]:
        if self.device.type != "cuda":
            return {"peak_gpu_memory_gb": None, "torch_peak_gb": None, "warp_gb": None, "device_used_gb": None}
        sync(self.device)
        torch_peak = torch.cuda.max_memory_allocated(self.device)
        warp_now = _warp_pool_bytes(self.device)
        warp = None if warp_now is None or self.warp_start is None else max(warp_now - self.warp_start, 0)
        free, total = torch.cuda.mem_get_info(self.device)
        return {"peak_gpu_memory_gb": round((torch_peak + (warp or 0)) / GB, 3), "torch_peak_gb": round(torch_peak / GB, 3),
                "warp_gb": None if warp is None else round(warp / GB, 3), "device_used_gb": round((total - free) / GB, 3)}


# --- timing proxies --------------------------------------------------------------------------------------------------
class CallTimer:
    """Exclusive wall time per category of the wrapped calls; a device sync around each call only while `profile`."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.profile = False
        self.audit: SyncAudit | None = None
        self.seconds: dict[str, float] = defaultdict(float)
        self._children: list[float] = []

    def reset(self) -> None:
        self.seconds = defaultdict(float)

    def run(self, category: str, fn: Callable, args: tuple, kwargs: dict) -> Any:
        if self.audit is not None:
            self.audit.categories.append(category)
        if self.profile:
            sync(self.device)
        self._children.append(0.0)
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            if self.profile:
                sync(self.device)
            elapsed = time.perf_counter() - start
            self.seconds[category] += elapsed - self._children.pop()  # a nested timed call counts once, inside
            if self._children:
                self._children[-1] += elapsed
            if self.audit is not None:
                self.audit.categories.pop()


class Timed:
    """Stands in for `obj`: methods named in `handlers` go through `handler(method, *args, **kwargs)`, everything else
    (attributes, assignments, isinstance) is `obj`'s."""

    def __init__(self, obj: Any, handlers: dict[str, Callable]) -> None:
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_handlers", handlers)

    @property
    def __class__(self):  # noqa: D105 - isinstance(proxy, type(obj)) stays true
        return type(self._obj)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._obj, name)
        handler = self._handlers.get(name)
        if handler is None or not callable(attr):
            return attr
        return lambda *args, **kwargs: handler(attr, *args, **kwargs)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._obj, name, value)

    def __call__(self, *args, **kwargs) -> Any:
        handler = self._handlers.get("__call__")
        return handler(self._obj, *args, **kwargs) if handler else self._obj(*args, **kwargs)


# --- host-sync audit -------------------------------------------------------------------------------------------------
def _packets(*names: str) -> set:
    return {getattr(torch.ops.aten, n) for n in names if hasattr(torch.ops.aten, n)}


SCALAR_READS = _packets("_local_scalar_dense", "item", "is_nonzero", "equal", "allclose")
SHAPE_FROM_DATA = _packets("nonzero", "_unique", "_unique2", "unique_dim", "unique_consecutive", "masked_select",
                           "bincount", "histc")
COPIES = _packets("_to_copy", "to", "copy_", "_copy_from")
INDEXING = _packets("index", "index_put", "index_put_", "_index_put_impl_")
SCALAR_CONSUMERS = INDEXING | COPIES | _packets("fill_")  # ops that take a lifted 0-dim value (`x[idx] = 0`)
_SKIP_DIRS = tuple(str(Path(m.__file__).resolve().parent) for m in (torch,))
_OPTIM_DIR = str(Path(torch.optim.__file__).resolve().parent)
_THIS = str(Path(__file__).resolve())


def _where(path: str) -> str:
    p = Path(path)
    with contextlib.suppress(ValueError):
        return str(p.resolve().relative_to(REPO))
    parts = p.parts
    return str(Path(*parts[parts.index("site-packages") + 1:])) if "site-packages" in parts else path


def _call_site() -> str:
    """`file:line (function)` of the innermost frame outside torch and this file, and its caller in the repo when the
    site is a library (tensordict, rsl_rl)."""
    frame = sys._getframe(2)
    while frame is not None and (frame.f_code.co_filename.startswith(_SKIP_DIRS) or frame.f_code.co_filename == _THIS):
        frame = frame.f_back
    if frame is None:
        return "?"
    site = f"{_where(frame.f_code.co_filename)}:{frame.f_lineno} ({frame.f_code.co_name})"
    if not frame.f_code.co_filename.startswith(str(REPO)):
        caller = frame.f_back
        while caller is not None and (not caller.f_code.co_filename.startswith(str(REPO))
                                      or caller.f_code.co_filename == _THIS):  # past the bench's own proxies
            caller = caller.f_back
        if caller is not None:
            site += f" <- {_where(caller.f_code.co_filename)}:{caller.f_lineno}"
    return site


def _device_of(value: Any) -> torch.device | None:
    return value.device if isinstance(value, torch.Tensor) else None


def _in_optimizer() -> bool:
    """True inside torch.optim: Adam's step counters are CPU tensors (not capturable): making and reading them never
    waits for the device."""
    frame = sys._getframe(3)
    while frame is not None:
        if frame.f_code.co_filename.startswith(_OPTIM_DIR):
            return True
        frame = frame.f_back
    return False


class SyncAudit(TorchDispatchMode):
    """Counts every torch op per (phase, category) and records, per call site, the ops that make the host wait for a
    CUDA device. On a CPU run it flags what would sync on CUDA: `.cpu()` / `.tolist()` reads and tensors made from
    Python data (torch.tensor, list indices)."""

    def __init__(self, run_device: torch.device) -> None:
        super().__init__()
        self.on_cpu = run_device.type == "cpu"
        self.phase = "collection"
        self.categories: list[str] = []
        self.ops: dict[tuple[str, str], int] = defaultdict(int)
        self.syncs: dict[tuple[str, str, str, str, str], int] = defaultdict(int)
        self.warp_launches: dict[tuple[str, str], int] = defaultdict(int)
        self._pending: tuple[tuple, torch.Tensor] | None = None
        self._methods: dict[str, Any] = {}

    @property
    def category(self) -> str:
        return self.categories[-1] if self.categories else "runner"

    def _sync_kind(self, func, args, kwargs) -> str | None:
        packet = func.overloadpacket
        if packet in SCALAR_READS:
            if all(isinstance(a, torch.Tensor) and a.device.type == "cpu" for a in args[:1]) and _in_optimizer():
                return None
            return "scalar read (.item(), bool(), if tensor)"
        if packet is torch.ops.aten.lift_fresh:
            if _in_optimizer():
                return None
            return "torch.tensor(Python data) or a list index: an H2D copy + stream sync on CUDA"
        if packet in SHAPE_FROM_DATA:
            return f"output size from data ({packet.__name__})"
        if packet is torch.ops.aten.repeat_interleave and kwargs.get("output_size") is None and \
                isinstance(args[0], torch.Tensor) and len(args) == 1:
            return "output size from data (repeat_interleave)"
        if packet in INDEXING:
            indices = args[1] if len(args) > 1 else ()
            if any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in indices or ()):
                return "boolean-mask index (nonzero)"
        if packet in COPIES:
            if packet in (torch.ops.aten.copy_, torch.ops.aten._copy_from):
                src, dst = _device_of(args[1]), _device_of(args[0])
            else:  # to / _to_copy: the target device is a keyword or (to.device) a positional argument
                src = _device_of(args[0])
                dst = kwargs.get("device") or next((a for a in args[1:] if isinstance(a, torch.device)), None)
            if src is not None and dst is not None and torch.device(dst).type != src.type:
                return f"copy {src.type} -> {torch.device(dst).type}"
        return None

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if self._pending is not None:
            record, lifted = self._pending
            self._pending = None
            # `x[idx] = 0` lifts the 0 on a CPU run only; on CUDA it is a device scalar: no copy, no sync
            if not (func.overloadpacket in SCALAR_CONSUMERS and any(a is lifted for a in args)):
                self.syncs[record] += 1
        out = func(*args, **kwargs)
        key = (self.phase, self.category)
        self.ops[key] += 1
        kind = self._sync_kind(func, args, kwargs)
        if kind is not None:
            record = (self.phase, self.category, _call_site(), str(func.overloadpacket.__name__), kind)
            if func.overloadpacket is torch.ops.aten.lift_fresh and self.on_cpu and out.dim() == 0:
                self._pending = (record, out)
            else:
                self.syncs[record] += 1
        return out

    def _host_read(self, name: str) -> Callable:
        """Tensor.<name> that records its call site: on a CPU run `.cpu()` / `.tolist()` dispatch nothing visible."""
        method = getattr(torch.Tensor, name)

        def read(tensor, *args, **kwargs):
            record = (self.phase, self.category, _call_site(), name, f"host read (.{name}()): a D2H copy on CUDA")
            self.syncs[record] += 1
            return method(tensor, *args, **kwargs)
        return read

    def __enter__(self):
        out = super().__enter__()
        self._methods = {}
        if self.on_cpu:
            for name in ("cpu", "tolist"):
                self._methods[name] = torch.Tensor.__dict__.get(name)
                setattr(torch.Tensor, name, self._host_read(name))
        return out

    def __exit__(self, *exc):
        for name, original in self._methods.items():
            if original is None:
                delattr(torch.Tensor, name)  # the method lived on torch._C.TensorBase
            else:
                setattr(torch.Tensor, name, original)
        self._methods = {}
        if self._pending is not None:
            self.syncs[self._pending[0]] += 1
            self._pending = None
        return super().__exit__(*exc)

    @contextlib.contextmanager
    def counting_warp_launches(self):
        """Counts warp kernel and graph launches per (phase, category) while active."""
        originals = {name: getattr(wp, name) for name in ("launch", "launch_tiled", "capture_launch") if hasattr(wp, name)}

        def counted(fn):
            def launch(*args, **kwargs):
                self.warp_launches[(self.phase, self.category)] += 1
                return fn(*args, **kwargs)
            return launch

        for name, fn in originals.items():
            setattr(wp, name, counted(fn))
        try:
            yield
        finally:
            for name, fn in originals.items():
                setattr(wp, name, fn)

    def report(self, steps: int) -> dict:
        """Per env step for the collection phase, per iteration for the learning phase."""
        per = {"collection": float(steps), "learning": 1.0}
        counts: dict[str, dict[str, dict[str, float]]] = {"collection": {}, "learning": {}}
        sync_counts: dict[tuple[str, str], int] = defaultdict(int)
        for (phase, category, *_), n in self.syncs.items():
            sync_counts[(phase, category)] += n
        for key in sorted(set(self.ops) | set(self.warp_launches)):
            phase, category = key
            counts[phase][category] = {"torch_ops": round(self.ops.get(key, 0) / per[phase], 2),
                                       "host_syncs": round(sync_counts.get(key, 0) / per[phase], 2),
                                       "warp_launches": round(self.warp_launches.get(key, 0) / per[phase], 2)}
        sites = [{"phase": phase, "category": category, "site": site, "op": op, "kind": kind,
                  "count": round(n / per[phase], 3), "per": "env step" if phase == "collection" else "iteration"}
                 for (phase, category, site, op, kind), n in self.syncs.items()]
        sites.sort(key=lambda s: (s["phase"] != "collection", -s["count"]))
        return {"per_env_step": counts["collection"], "per_iteration_learning": counts["learning"],
                "sync_sites": sites}


def host_costs(runner, device: torch.device) -> dict[str, float]:
    """Host-side cost, without device syncs, of one small torch op and of one MuJoCo-Warp reset_data call (run twice
    per env.step by envs/legged_env.py; a no-op mask here, so the state is untouched)."""
    x = torch.zeros(runner.env.num_envs, device=device)
    for _ in range(10):
        x.add_(1.0)
    sync(device)
    n = 500
    start = time.perf_counter()
    for _ in range(n):
        x.add_(1.0)
    op_us = (time.perf_counter() - start) / n * 1e6
    sync(device)
    sim = runner.env.sim
    none = torch.zeros(runner.env.num_envs, dtype=torch.bool, device=device)
    sim.reset_worlds_masked(none)
    sync(device)
    calls = 10
    start = time.perf_counter()
    for _ in range(calls):
        sim.reset_worlds_masked(none)
    reset_ms = (time.perf_counter() - start) / calls * 1e3
    sync(device)
    return {"torch_op_host_us": round(op_us, 2), "reset_data_host_ms": round(reset_ms, 3)}


# --- the training probe ----------------------------------------------------------------------------------------------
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


# --- cases -----------------------------------------------------------------------------------------------------------
def env_case(task: str, stage: int, num_envs: int, device: torch.device, steps: int, overrides: dict) -> dict:
    import envs
    from envs.bench import env_rate, raw_physics_rate

    memory = MemoryProbe(device)
    memory.start()
    start = time.perf_counter()
    env = envs.make_env(task, num_envs=num_envs, device=str(device), stage=stage, **overrides)
    build_s = time.perf_counter() - start
    env_sps = env_rate(env, steps)
    physics_sps = raw_physics_rate(env, steps)
    decimation = env.cfg.sim.decimation
    row = {"task": task, "stage": stage, "num_envs": num_envs, "env_steps_per_s": round(env_sps, 1),
           "physics_steps_per_s": round(physics_sps, 1),
           "physics_limit_env_steps_per_s": round(physics_sps / decimation, 1),
           "env_over_physics_limit": round(env_sps / (physics_sps / decimation), 4), "decimation": decimation,
           "steps_timed": steps, "build_s": round(build_s, 2), **memory.read()}
    del env
    gc.collect()
    return row


def _train_dict(stage: int, steps_per_env: int | None, train_set: dict | None = None) -> tuple[Any, dict]:
    import envs
    from configs.overrides import apply_overrides

    cfg = apply_overrides(envs.get_task("go2_mbc").train_cfg(stage=stage), train_set)
    train = cfg.to_rsl_rl_dict(run_name="bench")
    if steps_per_env is not None:
        train["num_steps_per_env"] = steps_per_env
    return cfg, train


def _make_runner(stage: int, num_envs: int, device: torch.device, overrides: dict, log_dir: Path,
                 steps_per_env: int | None, stage1_checkpoint: Path | None, train_set: dict | None = None):
    import envs
    from mbc_rl.runners.multi_agent_runner import MultiAgentRunner
    from mbc_rl.runners.roa_runner import RoaRunner

    cfg, train = _train_dict(stage, steps_per_env, train_set)
    torch.manual_seed(cfg.seed)
    env_overrides = {"seed": cfg.seed, **(STAGE2_ENV if stage == 2 else {}), **overrides}
    env = envs.make_env("go2_mbc", num_envs=num_envs, device=str(device), stage=stage, **env_overrides)
    if stage == 1:
        return RoaRunner(env, train, log_dir=str(log_dir), device=str(device))
    return MultiAgentRunner(env, train, log_dir=str(log_dir), device=str(device), stage1_checkpoint=stage1_checkpoint)


def _close_writer(runner) -> None:
    writer = getattr(runner.logger, "writer", None)
    if writer is not None and hasattr(writer, "close"):
        writer.close()  # its flush thread must stop before the temporary log dir goes


def train_case(stage: int, num_envs: int, device: torch.device, overrides: dict, log_dir: Path, warmup: int,
               iterations: int, profile_iterations: int, audit: bool, steps_per_env: int | None,
               stage1_checkpoint: Path | None = None, train_set: dict | None = None) -> tuple[dict, Path | None]:
    """One stage's `learn()` under the probe; returns its row and its newest checkpoint (the stage-2 hand-off)."""
    from mbc_rl.checkpoint import checkpoints_in

    memory = MemoryProbe(device)
    memory.start()
    start = time.perf_counter()
    runner = _make_runner(stage, num_envs, device, overrides, log_dir, steps_per_env, stage1_checkpoint, train_set)
    build_s = time.perf_counter() - start
    probe = TrainingProbe(runner, device, warmup, iterations, profile_iterations, audit)
    probe.install()
    try:
        runner.learn(probe.num_iterations, init_at_random_ep_len=True)
    finally:
        probe.remove()
        _close_writer(runner)
    steps = runner.cfg["num_steps_per_env"] * runner.env.num_envs
    row = {"stage": stage, "task": "go2_mbc", "num_envs": num_envs, "num_steps_per_env": runner.cfg["num_steps_per_env"],
           "steps_per_iteration": steps, "warmup_iterations": warmup, "timed_iterations": iterations,
           "profiled_iterations": profile_iterations, "build_s": round(build_s, 2),
           **probe.summary(steps), **memory.read()}
    found = checkpoints_in(log_dir)
    del runner, probe
    gc.collect()
    return row, (found[-1][1] if found else None)


def make_stage1_checkpoint(num_envs: int, device: torch.device, overrides: dict, log_dir: Path,
                           steps_per_env: int | None) -> Path:
    """One stage-1 iteration in `log_dir`: the stage-1 checkpoint (weights, VAE, tau) stage 2 starts from."""
    from mbc_rl.checkpoint import checkpoints_in

    runner = _make_runner(1, num_envs, device, overrides, log_dir, steps_per_env, None)
    try:
        runner.learn(1)
    finally:
        _close_writer(runner)
    del runner
    gc.collect()
    return checkpoints_in(log_dir)[-1][1]


# --- metadata, targets, tables ---------------------------------------------------------------------------------------
def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def metadata(device: torch.device, argv: list[str], quick: bool) -> dict:
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else _cpu_name()
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "card": card, "device": str(device), "quick": quick,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": _git("rev-parse", "HEAD"), "git_dirty": None if status is None else bool(status),
        "command": "python -m mbc_rl.bench " + shlex.join(argv),
        "host": platform.node(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__, "warp": wp.__version__,
                     "mujoco_warp": _version("mujoco-warp"), "mujoco": _version("mujoco"),
                     "rsl_rl": _version("rsl-rl-lib"), "cuda": torch.version.cuda},
    }


def targets(result: dict, device: torch.device) -> list[dict]:
    """The issue's targets; `pass` is None where a target does not apply to this run (device, card or size)."""
    out = []
    for row in result["env"]:
        if row["task"] == "go2_mbc":
            out.append({"name": f"go2_mbc env steps/s >= {TARGET_ENV_RATIO} x physics/decimation ({row['num_envs']} envs)",
                        "value": row["env_over_physics_limit"], "pass": row["env_over_physics_limit"] >= TARGET_ENV_RATIO})
    stage2 = result["train"].get("stage2")
    if stage2 is not None and "train_steps_per_s" in stage2:
        applies = device.type == "cuda" and "H100" in result["meta"]["card"] and stage2["num_envs"] == 4096
        value = stage2["train_steps_per_s"]
        out.append({"name": "stage-2 training >= 150k env steps/s at 4096 envs on H100", "value": value,
                    "pass": (value >= TARGET_STAGE2_STEPS) if applies else None})
    peaks = [r["peak_gpu_memory_gb"] for r in [*result["env"], *result["train"].values()]
             if r.get("peak_gpu_memory_gb") is not None]
    out.append({"name": f"peak GPU memory <= {TARGET_MEMORY_GB:g} GB (largest case)", "value": max(peaks) if peaks else None,
                "pass": (max(peaks) <= TARGET_MEMORY_GB) if peaks else None})
    return out


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 100 else f"{value:.3g}"
    return str(value)


def markdown(result: dict) -> str:
    meta = result["meta"]
    lines = [f"### mbc bench: {meta['card']} ({meta['device']}), {meta['date']}, commit {(meta['git_commit'] or '?')[:10]}"
             f"{' (dirty)' if meta['git_dirty'] else ''}", "", f"`{meta['command']}`", ""]
    if result["env"]:
        lines += ["| task | envs | env steps/s | physics steps/s | physics / decimation | env / limit | peak GB |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for r in result["env"]:
            lines.append(f"| {r['task']} (stage {r['stage']}) | {r['num_envs']} | {_fmt(r['env_steps_per_s'])} | "
                         f"{_fmt(r['physics_steps_per_s'])} | {_fmt(r['physics_limit_env_steps_per_s'])} | "
                         f"{_fmt(r['env_over_physics_limit'])} | {_fmt(r['peak_gpu_memory_gb'])} |")
        lines.append("")
    if result["train"]:
        lines += ["| training | envs | train steps/s | collection steps/s | sim | act | learn | other | peak GB |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, r in result["train"].items():
            c = r.get("split_coarse", {})
            lines.append(f"| {name} | {r['num_envs']} | {_fmt(r.get('train_steps_per_s'))} | "
                         f"{_fmt(r.get('collection_steps_per_s'))} | {_fmt(c.get('simulation'))} | "
                         f"{_fmt(c.get('inference'))} | {_fmt(c.get('learning'))} | {_fmt(c.get('other'))} | "
                         f"{_fmt(r.get('peak_gpu_memory_gb'))} |")
        lines.append("")
        for name, r in result["train"].items():
            sites = [s for s in r.get("hot_path", {}).get("sync_sites", []) if s["phase"] == "collection"]
            if sites:
                lines += [f"{name}: host syncs per env step (CUDA semantics)", "", "| per step | category | op | site |",
                          "|---:|---|---|---|"]
                lines += [f"| {s['count']:g} | {s['category']} | {s['op']} | {s['site']} |" for s in sites]
                lines.append("")
    lines += ["| target | value | pass |", "|---|---:|---|"]
    lines += [f"| {t['name']} | {_fmt(t['value'])} | {_fmt(t['pass'])} |" for t in result["targets"]]
    return "\n".join(lines)


# --- command line ----------------------------------------------------------------------------------------------------
FULL = {"num_envs": [1024, 4096, 8192], "env_steps": 200, "train_envs": 4096, "warmup_iterations": 1,
        "iterations": 5, "profile_iterations": 3, "steps_per_env": None, "threads": None}
QUICK = {"num_envs": [16, 32], "env_steps": 5, "train_envs": 16, "warmup_iterations": 1, "iterations": 1,
         "profile_iterations": 1, "steps_per_env": 8, "threads": 1}


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mbc_rl.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="CI size: 16/32 envs, small terrain, 8-step rollouts, 1+1+1+1 iterations, one torch thread")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--num-envs", type=int, nargs="+", default=None, help="env-case world counts (default 1024 4096 8192)")
    p.add_argument("--tasks", nargs="*", default=["go2_flat", "go2_mbc"], help="env cases; none: skip them")
    p.add_argument("--env-steps", type=int, default=None, help="timed env / physics steps per env case (default 200)")
    p.add_argument("--train-stages", type=int, nargs="*", default=[1, 2], choices=[1, 2], help="none: skip training")
    p.add_argument("--train-envs", type=int, default=None, help="envs of the training cases (default 4096)")
    p.add_argument("--warmup-iterations", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="timed training iterations (default 5)")
    p.add_argument("--profile-iterations", type=int, default=None, help="iterations with a sync per call (default 3)")
    p.add_argument("--steps-per-env", type=int, default=None, help="rollout length (default: the config's 21)")
    p.add_argument("--no-audit", action="store_true", help="skip the host-sync audit iteration")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: torch's; --quick: 1, small CPU ops are faster unthreaded)")
    p.add_argument("--set", dest="env_set", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override for every case, e.g. --set terrain.num_rows=4 (repeatable)")
    p.add_argument("--train-set", dest="train_set", action="append", default=[], metavar="KEY=VALUE",
                   help="training config override for each training case (not the stage-1 hand-off), "
                        "e.g. --train-set runner.cuda_graph_update=true (repeatable)")
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.iterations < 1:
        p.error("--iterations must be >= 1 (the throughput comes from the timed iterations)")
    if args.warmup_iterations < 1:
        p.error("--warmup-iterations must be >= 1 (the first iteration captures graphs and compiles kernels)")
    return args


def run(args: argparse.Namespace, argv: list[str]) -> dict:
    import envs  # noqa: F401 - registers the tasks
    from configs.overrides import parse_set_args

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", torch.cuda.current_device())
    overrides = {**(QUICK_TERRAIN if args.quick else {}), **parse_set_args(args.env_set)}
    train_set = parse_set_args(args.train_set)
    started = time.perf_counter()
    result: dict[str, Any] = {"meta": metadata(device, argv, args.quick),
                              "config": {"num_envs": args.num_envs, "tasks": args.tasks, "env_steps": args.env_steps,
                                         "train_stages": args.train_stages, "train_envs": args.train_envs,
                                         "warmup_iterations": args.warmup_iterations, "iterations": args.iterations,
                                         "profile_iterations": args.profile_iterations,
                                         "steps_per_env": args.steps_per_env, "audit": not args.no_audit,
                                         "train_overrides": train_set,
                                         "env_overrides": overrides},
                              "env": [], "train": {}}
    for task in args.tasks:
        stage, task_overrides = (2, {**STAGE2_ENV, **overrides}) if task == "go2_mbc" else (1, overrides)
        for n in args.num_envs:
            log(f"env case {task} stage {stage}, {n} envs on {device}")
            result["env"].append(env_case(task, stage, n, device, args.env_steps, task_overrides))
    with tempfile.TemporaryDirectory(prefix="mbc_bench_") as tmp:
        stage1_checkpoint = None
        for stage in sorted(args.train_stages):
            if stage == 2 and stage1_checkpoint is None:
                log("stage 2 needs a stage-1 checkpoint: one stage-1 iteration in a temporary log dir")
                stage1_checkpoint = make_stage1_checkpoint(min(args.train_envs, 256), device, overrides,
                                                           Path(tmp) / "stage1_handoff", args.steps_per_env)
            log(f"training case stage {stage}, {args.train_envs} envs on {device}")
            row, checkpoint = train_case(stage, args.train_envs, device, overrides, Path(tmp) / f"stage{stage}",
                                         args.warmup_iterations, args.iterations, args.profile_iterations,
                                         not args.no_audit, args.steps_per_env, stage1_checkpoint, train_set)
            result["train"][f"stage{stage}"] = row
            if stage == 1:
                stage1_checkpoint = checkpoint
    result["targets"] = targets(result, device)
    result["meta"]["wall_s"] = round(time.perf_counter() - started, 1)
    return result


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    with contextlib.redirect_stdout(sys.stderr):  # library prints (rsl-rl, the runners) stay off the JSON
        result = run(args, argv)
    text = json.dumps(result, indent=2)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    print()
    print(markdown(result), flush=True)
    return result


if __name__ == "__main__":
    main()
