"""The host-sync audit: a TorchDispatchMode that counts torch ops and warp launches per (phase, category) and
records, per call site, the ops that make the host wait for a CUDA device; and host_costs(), the host time of one
small op and one reset_data call."""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import torch
import warp as wp
from torch.utils._python_dispatch import TorchDispatchMode

from mbc_rl.bench.paths import REPO
from mbc_rl.bench.timing import sync


def _packets(*names: str) -> set:
    return {getattr(torch.ops.aten, n) for n in names if hasattr(torch.ops.aten, n)}


SCALAR_READS = _packets("_local_scalar_dense", "item", "is_nonzero", "equal", "allclose")
SHAPE_FROM_DATA = _packets("nonzero", "_unique", "_unique2", "unique_dim", "unique_consecutive", "masked_select",
                           "bincount", "histc")
COPIES = _packets("_to_copy", "to", "copy_", "_copy_from")
INDEXING = _packets("index", "index_put", "index_put_", "_index_put_impl_")
SCALAR_CONSUMERS = INDEXING | COPIES | _packets("fill_")  # ops that take a lifted 0-dim value (`x[idx] = 0`)
# frames carry the path a module was imported by: both spellings, so a symlinked venv (.venv -> elsewhere) still matches
_SKIP_DIRS = tuple({str(Path(torch.__file__).parent), str(Path(torch.__file__).resolve().parent)})
_OPTIM_DIRS = tuple({str(Path(torch.optim.__file__).parent), str(Path(torch.optim.__file__).resolve().parent)})
TOP_OP_SITES = 12  # rows per phase in the report's op_sites
_THIS = str(Path(__file__).resolve().parent)  # the bench package: a frame in any of its files is the bench's own


def _is_bench(filename: str) -> bool:
    return str(Path(filename).parent) == _THIS


@functools.lru_cache(maxsize=None)  # one lookup per file: the audit asks for every torch op
def _where(path: str) -> str:
    p = Path(path)
    with contextlib.suppress(ValueError):
        return str(p.resolve().relative_to(REPO))
    parts = p.parts
    return str(Path(*parts[parts.index("site-packages") + 1:])) if "site-packages" in parts else path


def _innermost_frame(depth: int):
    """The innermost frame outside torch and the bench package, `depth` frames above the caller's."""
    frame = sys._getframe(depth + 1)
    while frame is not None and (frame.f_code.co_filename.startswith(_SKIP_DIRS)
                                 or _is_bench(frame.f_code.co_filename)):
        frame = frame.f_back
    return frame


def _op_site() -> str:
    """`file (function)` of the code that issued a torch op (backward's ops: the function that called backward)."""
    frame = _innermost_frame(2)
    return "?" if frame is None else f"{_where(frame.f_code.co_filename)} ({frame.f_code.co_name})"


def _call_site() -> str:
    """`file:line (function)` of the innermost frame outside torch and the bench package, and its caller in the repo
    when the site is a library (tensordict, rsl_rl)."""
    frame = _innermost_frame(2)
    if frame is None:
        return "?"
    site = f"{_where(frame.f_code.co_filename)}:{frame.f_lineno} ({frame.f_code.co_name})"
    if not frame.f_code.co_filename.startswith(str(REPO)):
        caller = frame.f_back
        while caller is not None and (not caller.f_code.co_filename.startswith(str(REPO))
                                      or _is_bench(caller.f_code.co_filename)):  # past the bench's own proxies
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
        if frame.f_code.co_filename.startswith(_OPTIM_DIRS):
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
        self.op_sites: dict[tuple[str, str], int] = defaultdict(int)  # (phase, file (function)) -> torch ops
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
        self.op_sites[(self.phase, _op_site())] += 1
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
        # where the host's torch ops come from: the functions that issue the most, per env step / per iteration
        top = {phase: sorted(((n, site) for (p, site), n in self.op_sites.items() if p == phase), reverse=True)
               for phase in per}
        op_sites = [{"phase": phase, "site": site, "torch_ops": round(n / per[phase], 2)}
                    for phase in per for n, site in top[phase][:TOP_OP_SITES]]
        return {"per_env_step": counts["collection"], "per_iteration_learning": counts["learning"],
                "sync_sites": sites, "op_sites": op_sites}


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
