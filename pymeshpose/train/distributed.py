"""Distributed data parallel plumbing: one process per device, launched by ``torchrun``.

``torchrun --nnodes N --nproc_per_node P ... -m pymeshpose.cli.main train ...`` sets RANK,
WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; :func:`init_distributed` reads them (or takes
them explicitly, e.g. with a ``file://`` init method), joins the process group (gloo on CPU, NCCL on
CUDA) and picks the device. Every process trains on its own shard of each batch; DDP averages the
gradients, so W processes with batch B / W step like one process with batch B. Only rank 0 writes
files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a (possibly one-process) run.

    Attributes:
        rank: global rank, 0 .. world_size - 1.
        world_size: number of processes.
        local_rank: rank on this machine (selects the CUDA device).
        device: the device this process computes on.
        owns_group: this context created the process group (and :func:`shutdown` destroys it).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    owns_group: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(
    device: str = "cpu",
    *,
    init_method: str | None = None,
    rank: int | None = None,
    world_size: int | None = None,
    local_rank: int | None = None,
) -> DistContext:
    """Joins the process group when the run has several processes; returns this process's context.

    Args:
        device: ``"cpu"`` (backend gloo) or ``"cuda"`` (backend NCCL, device ``cuda:<local_rank>``).
        init_method: process-group rendezvous (e.g. ``"file:///tmp/x"``); None: ``env://`` (torchrun).
        rank, world_size, local_rank: None reads RANK, WORLD_SIZE, LOCAL_RANK from the environment
            (torchrun's variables), defaulting to a single process.

    Raises:
        ValueError: an unknown device, or CUDA asked for but not available.
    """
    kind = device.split(":")[0]
    if kind not in ("cpu", "cuda"):
        raise ValueError(f"device: expected 'cpu' or 'cuda', got {device!r}")
    if kind == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: 'cuda' asked for, but torch sees no CUDA device")
    rank = int(os.environ.get("RANK", 0)) if rank is None else rank
    world_size = int(os.environ.get("WORLD_SIZE", 1)) if world_size is None else world_size
    local_rank = int(os.environ.get("LOCAL_RANK", rank)) if local_rank is None else local_rank
    if not 0 <= rank < world_size:
        raise ValueError(f"rank: expected 0 <= rank < world_size = {world_size}, got {rank}")
    if kind == "cuda":
        index = local_rank if device == "cuda" else int(device.split(":")[1])
        torch.cuda.set_device(index)
        dev = torch.device("cuda", index)
    else:
        dev = torch.device("cpu")
    owns = False
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(
            "nccl" if kind == "cuda" else "gloo", init_method=init_method or "env://", rank=rank, world_size=world_size
        )
        owns = True
    return DistContext(rank=rank, world_size=world_size, local_rank=local_rank, device=dev, owns_group=owns)


def shutdown(ctx: DistContext) -> None:
    """Leaves the process group if ``ctx`` created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: nn.Module, ctx: DistContext) -> nn.Module:
    """``model`` itself in a one-process run, else a DistributedDataParallel around it.

    DDP broadcasts rank 0's parameters and buffers at construction and averages gradients in
    ``backward``; it only sees work done through ``forward`` (call the wrapper, not its methods).
    """
    if not ctx.distributed:
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (or the module itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def all_reduce_sum(x: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """The element-wise sum of ``x`` over all processes (``x`` itself in a one-process run)."""
    if not ctx.distributed:
        return x
    y = x.to(ctx.device if ctx.device.type == "cuda" else "cpu").clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y.to(x.device)


def gather_objects(obj: Any, ctx: DistContext) -> list[Any]:
    """Every process's ``obj`` in rank order (picklable objects; sent within the run only)."""
    if not ctx.distributed:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any, ctx: DistContext, src: int = 0) -> Any:
    """Rank ``src``'s ``obj`` on every process."""
    if not ctx.distributed:
        return obj
    box = [obj if ctx.rank == src else None]
    dist.broadcast_object_list(box, src=src, device=ctx.device if ctx.device.type == "cuda" else None)
    return box[0]


def barrier(ctx: DistContext) -> None:
    """Waits for every process (no-op in a one-process run)."""
    if ctx.distributed:
        if ctx.device.type == "cuda":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()
