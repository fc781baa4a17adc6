"""Multi-GPU training under torchrun: the process group and the collectives every learner of ours shares.

rsl-rl's recipe (runners/on_policy_runner.py, algorithms/ppo.py), applied to every network we train: one process per
GPU on `cuda:<LOCAL_RANK>` (NCCL; gloo on the CPU, for tests), each simulating its own envs; rank 0's parameters are
broadcast before training; every optimizer step averages its gradients over the ranks; a KL-adaptive rate is set by
rank 0 from the KL averaged over the ranks and broadcast; rank 0 alone logs and writes checkpoints.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import torch
import torch.distributed as dist
import torch.nn as nn

from rsl_rl.utils import reduce_gradients_in_buckets

GRAD_BUCKET_MB = 25.0  # rsl-rl PPO's default `grad_reduce_bucket_mb`


def torchrun_ranks() -> tuple[int, int, int]:
    """(global rank, local rank, world size) from torchrun's environment; (0, 0, 1) outside torchrun."""
    return int(os.getenv("RANK", "0")), int(os.getenv("LOCAL_RANK", "0")), int(os.getenv("WORLD_SIZE", "1"))


def backend_for(device: str | torch.device) -> str:
    """NCCL between GPUs, gloo between CPU processes."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def init_process_group(device: str | torch.device) -> dict | None:
    """Join torchrun's process group (once per process) for `device`; rsl-rl's `multi_gpu` dict, None on one process.

    On CUDA the device must be `cuda:<LOCAL_RANK>` (rsl-rl's check); the CPU (gloo) is allowed for tests.
    """
    rank, local_rank, world_size = torchrun_ranks()
    if world_size <= 1:
        return None
    if local_rank >= world_size or rank >= world_size:
        raise ValueError(f"rank {rank} / local rank {local_rank} must be below the world size {world_size}")
    device = torch.device(device)
    if device.type == "cuda" and device != torch.device(f"cuda:{local_rank}"):
        raise ValueError(f"Device '{device}' does not match expected device for local rank '{local_rank}' "
                         f"(cuda:{local_rank}).")
    if device.type not in ("cuda", "cpu"):
        raise ValueError(f"multi-process training runs on cuda:<local rank> or the CPU, not '{device}'")
    if device.type == "cuda":
        torch.cuda.set_device(local_rank)  # NCCL's communicator and broadcast_object_list use the current device
    if not dist.is_initialized():
        dist.init_process_group(backend=backend_for(device), rank=rank, world_size=world_size)
    elif dist.get_world_size() != world_size or dist.get_rank() != rank:
        raise RuntimeError(f"a process group of {dist.get_world_size()} ranks is already up; torchrun: {world_size}")
    return {"global_rank": rank, "local_rank": local_rank, "world_size": world_size}


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def global_rank() -> int:
    return dist.get_rank() if is_distributed() else 0


def shutdown() -> None:
    """Leave the process group (torch warns about groups still open at exit)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def from_rank0(obj):
    """Rank 0's value of a picklable object on every rank (e.g. a timestamped run directory); `obj` on one process."""
    if not is_distributed():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def average_gradients(params: Iterable[nn.Parameter], world_size: int, bucket_mb: float = GRAD_BUCKET_MB) -> None:
    """Average the gradients of `params` over the ranks before an optimizer step (a no-op on one process)."""
    if world_size > 1:
        reduce_gradients_in_buckets(params, world_size, bucket_mb)


def broadcast_module(module: nn.Module, src: int = 0) -> None:
    """Copy rank `src`'s parameters and buffers into `module` on every rank."""
    if is_distributed():
        for tensor in module.state_dict().values():
            dist.broadcast(tensor, src=src)


def all_reduce_mean(value: torch.Tensor) -> torch.Tensor:
    """The mean of a tensor over the ranks (a new tensor)."""
    if not is_distributed():
        return value
    out = value.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def broadcast_float(value: float, device: str | torch.device, src: int = 0) -> float:
    """Rank `src`'s float on every rank, in float64 so it arrives bit for bit."""
    if not is_distributed():
        return value
    box = torch.tensor(value, dtype=torch.float64, device=device)
    dist.broadcast(box, src=src)
    return box.item()


def all_gather_cat(rows: torch.Tensor) -> torch.Tensor:
    """Every rank's `rows` [n_r, ...] concatenated in rank order (n_r may differ between ranks, or be 0)."""
    if not is_distributed():
        return rows
    world_size = dist.get_world_size()
    count = torch.tensor([rows.shape[0]], dtype=torch.long, device=rows.device)
    counts = [torch.zeros_like(count) for _ in range(world_size)]
    dist.all_gather(counts, count)
    counts = [int(c.item()) for c in counts]
    if max(counts) == 0:
        return rows
    padded = torch.zeros(max(counts), *rows.shape[1:], dtype=rows.dtype, device=rows.device)
    padded[: rows.shape[0]] = rows
    gathered = [torch.empty_like(padded) for _ in range(world_size)]
    dist.all_gather(gathered, padded.contiguous())
    return torch.cat([g[:n] for g, n in zip(gathered, counts)])
