"""Timing and memory measurement: the device sync, the per-case memory probe (torch's peak allocation plus warp's
memory pool) and the `Timed` proxies whose calls `CallTimer` times by category."""

from __future__ import annotations

import gc
import time
from collections import defaultdict
from typing import TYPE_CHECKING, Any, Callable

import torch
import warp as wp

if TYPE_CHECKING:  # CallTimer.audit's annotation only: sync_audit imports this module
    from mbc_rl.bench.sync_audit import SyncAudit

GB = 1e9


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
