"""CUDA-graph replay of the minibatch steps of a PPO update (`runner.cuda_graph_update`).

On the GPU the updates are host-bound: ~16k small torch ops per stage-2 iteration at ~7 us of host time each
(docs/DESIGN.md, "Benchmarks"). A minibatch step (forward, backward, gradient clipping, optimizer step) has fixed
shapes and no host reads, so it is captured once and replayed: one launch instead of hundreds of ops.

- `load(batch)` copies each minibatch into static buffers (one set per algorithm, shared by its steps).
- `run(name, step, batch, optimizers)`: the first `warmup` calls run `step` eagerly on a side stream (as
  torch.cuda.graphs asks; they are real training steps), the next one captures it, every later one replays it.
  Outputs are static tensors that the next replay overwrites: read them before (run_update sums them at once).
- What may change between replays lives in tensors: the learning rate (`make_capturable`; a KL-adaptive rate is
  then adapted on the device, inside the step, as the eager rule does it on the host) and ROA's coefficient.
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDict

from rsl_rl.storage import RolloutStorage


def _clone(value: Any) -> Any:
    if isinstance(value, (torch.Tensor, TensorDict)):
        return value.clone()
    if isinstance(value, tuple):
        return tuple(_clone(v) for v in value)
    return value


def _copy(dst: Any, src: Any) -> None:
    if isinstance(dst, TensorDict):
        dst.update_(src)
    elif isinstance(dst, torch.Tensor):
        dst.copy_(src)
    elif isinstance(dst, tuple):
        for d, s in zip(dst, src):
            _copy(d, s)


def make_capturable(optimizer: torch.optim.Optimizer, device: torch.device, capturable: bool = True) -> None:
    """Adam/AdamW that a graph can hold: `capturable`, the learning rate a device tensor, step counts on the device.
    Idempotent (a checkpoint load puts float rates back). `capturable=False`: the tensor rate only (CPU tests)."""
    for group in optimizer.param_groups:
        if "capturable" not in group:
            raise ValueError(f"cuda_graph_update needs Adam or AdamW, got {type(optimizer).__name__} "
                             "(fix: algorithm.optimizer=adam, or runner.cuda_graph_update=False)")
        group["capturable"] = group["capturable"] or capturable
        if not torch.is_tensor(group["lr"]):
            # CUDA's fused Adam reads a float32 rate; float64 on the CPU keeps the static path equal to eager
            dtype = torch.float64 if device.type == "cpu" else torch.float32
            group["lr"] = torch.tensor(float(group["lr"]), device=device, dtype=dtype)
    for state in optimizer.state.values():
        if "step" in state:
            state["step"] = state["step"].to(device=device, dtype=torch.float32)


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """In place where the rate is a tensor (a captured graph reads that tensor), else as rsl-rl sets it."""
    for group in optimizer.param_groups:
        if torch.is_tensor(group["lr"]):
            group["lr"].fill_(lr)
        else:
            group["lr"] = lr


def portable_state(saved: dict) -> dict:
    """A checkpoint's optimizer states as eager Adam writes them (float rate, not capturable), so a graphed run
    resumes anywhere, the CPU included."""
    for key, state in saved.items():
        if key.endswith("optimizer_state_dict"):
            for group in state["param_groups"]:
                if torch.is_tensor(group.get("lr")):
                    group["lr"] = float(group["lr"])
                if "capturable" in group:
                    group["capturable"] = False
    return saved


def run_step(graphed: GraphedUpdate | None, name: str, step: Callable[[RolloutStorage.Batch], Any],
             batch: RolloutStorage.Batch, optimizer: torch.optim.Optimizer) -> Any:
    """`step(batch)`, or its CUDA-graph replay when the algorithm has a `graphed` (runner.cuda_graph_update)."""
    return step(batch) if graphed is None else graphed.run(name, step, batch, [optimizer])


class GraphedUpdate:
    """Static minibatch buffers and one CUDA graph per step function of one algorithm. `capture=False` runs every
    step eagerly on the static buffers (any device): the same data path without graphs, to test against."""

    def __init__(self, device: torch.device | str, warmup: int = 3, capture: bool = True) -> None:
        self.device = torch.device(device)
        self.capture = capture
        if capture and self.device.type != "cuda":
            raise ValueError(f"cuda_graph_update needs a CUDA device, got {self.device} "
                             "(fix: --device cuda, or --train-set runner.cuda_graph_update=False)")
        self.warmup = warmup
        self.batch: RolloutStorage.Batch | None = None
        self.graphs: dict[str, torch.cuda.CUDAGraph] = {}
        self.outputs: dict[str, Any] = {}
        self.calls: dict[str, int] = {}
        self._side: torch.cuda.Stream | None = None  # the warm-up stream

    def load(self, batch: RolloutStorage.Batch) -> RolloutStorage.Batch:
        """Copy a minibatch into the static buffers (allocated on the first call) and return them."""
        if self.batch is None:
            self.batch = RolloutStorage.Batch(**{k: _clone(v) for k, v in vars(batch).items()})
        else:
            for key, value in vars(batch).items():
                _copy(getattr(self.batch, key), value)
        return self.batch

    def run(self, name: str, step: Callable[[RolloutStorage.Batch], Any], batch: RolloutStorage.Batch,
            optimizers: list[torch.optim.Optimizer]) -> Any:
        """`step(batch)` on the static batch: eager warm-up, then capture, then replay."""
        if batch is not self.batch:
            raise RuntimeError("GraphedUpdate.run needs the batch that load() returned")
        if name in self.graphs:
            self.graphs[name].replay()
            return self.outputs[name]
        for optimizer in optimizers:  # the same optimizer state and rate tensors in warm-up, capture and replays
            make_capturable(optimizer, self.device, capturable=self.capture)
        if not self.capture:
            return step(batch)
        calls = self.calls[name] = self.calls.get(name, 0) + 1
        if calls <= self.warmup:
            side = self._side = self._side or torch.cuda.Stream(self.device)
            side.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(side):
                out = step(batch)
            torch.cuda.current_stream(self.device).wait_stream(side)
            return out
        for optimizer in optimizers:
            optimizer.zero_grad(set_to_none=True)  # gradients allocated inside the capture: assigned, not summed
        torch.cuda.synchronize(self.device)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            self.outputs[name] = step(batch)
        self.graphs[name] = graph
        graph.replay()  # capture records without running
        return self.outputs[name]
