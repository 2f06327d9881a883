"""Data-parallel training: the process group from `torchrun`, batch shards and gradient averaging.

`mdda train` runs in one process unless it is started by `torchrun` (which sets
``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``)::

    torchrun --nproc_per_node 4 "$(which mdda)" train --policy 3dda --device cuda ...

Every rank draws the same global batch indices from the step's seeded RNG and takes its own
contiguous shard, so the global batch is the single-process batch. Policies compute their
loss in a method (``compute_loss``), not in ``forward``, so gradients are averaged with an
explicit all-reduce after ``backward`` rather than through the DDP wrapper's forward hooks;
with equal shards and mean losses, the averaged gradient is the gradient of the mean loss
over the whole batch. Only rank 0 validates and writes checkpoints and logs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["DistributedContext", "init_distributed", "resolve_device", "shard_indices", "average_gradients",
           "broadcast_parameters"]


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in the training job: rank, number of processes, and its device."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Whether this process validates and writes checkpoints and logs (rank 0)."""
        return self.rank == 0


def resolve_device(device: str, local_rank: int = 0) -> torch.device:
    """``"cpu"``, ``"cuda"`` (this process's GPU under torchrun) or ``"auto"`` (cuda when available)."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is visible to torch; use --device cpu")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if device != "cpu":
        raise ValueError(f"--device must be 'cpu', 'cuda' or 'auto', got '{device}'")
    return torch.device("cpu")


def init_distributed(device: str = "cpu") -> DistributedContext:
    """The process group when launched by torchrun (gloo on CPU, nccl on GPU), else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, local_rank)
    if world <= 1:
        return DistributedContext(0, 1, dev)
    import torch.distributed as dist

    if not dist.is_initialized():
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    return DistributedContext(dist.get_rank(), dist.get_world_size(), dev)


def shard_indices(indices: np.ndarray, rank: int, world_size: int) -> np.ndarray:
    """This rank's contiguous share of the global batch ``indices``; the batch must split evenly."""
    if len(indices) % world_size:
        raise ValueError(f"batch_size {len(indices)} does not split evenly over {world_size} processes; "
                         f"choose a multiple of {world_size}")
    per = len(indices) // world_size
    return indices[rank * per:(rank + 1) * per]


def average_gradients(model: nn.Module, world_size: int) -> None:
    """All-reduce every parameter gradient to its mean over the processes (no-op for one process)."""
    if world_size <= 1:
        return
    import torch.distributed as dist

    params = [p for p in model.parameters() if p.requires_grad]
    for p in params:  # a parameter unused on this shard still takes part, so every rank sends the same sizes
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    grads = [p.grad for p in params]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= world_size
    offset = 0
    for g in grads:
        g.copy_(flat[offset:offset + g.numel()].view_as(g))
        offset += g.numel()


def broadcast_parameters(model: nn.Module, world_size: int) -> None:
    """Copy rank 0's parameters and buffers to every process (they start, and stay, identical)."""
    if world_size <= 1:
        return
    import torch.distributed as dist

    for t in [*model.parameters(), *model.buffers()]:
        dist.broadcast(t.data, src=0)
