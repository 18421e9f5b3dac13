"""DDP through torchrun: relaunching a stage, joining the process group, wrapping the model.

Without torchrun (or with ``WORLD_SIZE`` 1) a process is rank 0 of 1 and nothing is wrapped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Distributed:
    """This process's place in a torchrun job (rank 0 of 1 without one)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def relaunch_with_torchrun(processes: int, script: str, argv: list[str]) -> bool:
    """Run ``script argv`` under torchrun with ``processes`` workers, unless this process is
    already one of them or one process is asked for. True if the job ran (this process should
    then exit)."""
    if processes <= 1 or "WORLD_SIZE" in os.environ:
        return False
    from torch.distributed.run import main as torchrun

    torchrun(["--standalone", f"--nproc-per-node={processes}", script, *argv])
    return True


def init_distributed(device: torch.device) -> Distributed:
    """Join the torchrun process group if ``WORLD_SIZE > 1``: gloo on CPU, nccl on CUDA."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Distributed()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size())


def process_device(device: torch.device, ddp: Distributed) -> torch.device:
    """This process's own GPU (``LOCAL_RANK``) in a multi-process CUDA job, else ``device``."""
    if device.type == "cuda" and ddp.world > 1:
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return device


def wrap_ddp(model: nn.Module, device: torch.device) -> nn.parallel.DistributedDataParallel:
    """``model`` in DistributedDataParallel (SyncBatchNorm first on CUDA, the only device that
    has it); the process group must exist. The wrapper shares ``model``'s parameters."""
    if device.type == "cuda":
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index or 0] if device.type == "cuda" else None
    )


def unwrap(model: nn.Module) -> nn.Module:
    """The network inside a DistributedDataParallel wrapper (or ``model`` itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def barrier(ddp: Distributed) -> None:
    """Wait for every process of a multi-process job (no-op for one process)."""
    if ddp.world > 1:
        dist.barrier()
