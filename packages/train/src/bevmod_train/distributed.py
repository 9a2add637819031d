"""Several processes through PyTorch's own engine: DDP launched by ``torchrun``, one process per device.

``torchrun`` sets RANK, WORLD_SIZE and LOCAL_RANK (and the rendezvous address);
without them training runs as one process. NCCL on CUDA, gloo on CPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from bevmod_core.workers import usable_cpus
from bevmod_model.runtime import choose_device


@dataclass(frozen=True)
class Processes:
    rank: int
    world: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def start(device: str) -> Processes:
    """Join the process group if launched by torchrun; pick this process's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local_rank = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = choose_device(device).type == "cuda"  # the one device choice, refusing a missing GPU
    if use_cuda:
        torch.cuda.set_device(local_rank)
    chosen = torch.device("cuda", local_rank) if use_cuda else torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return Processes(rank=rank, world=world, device=chosen)


def cpu_threads(requested: int, workers: int, world: int) -> int:
    """Intra-op threads for a CPU process: ``requested``, or (0) this process's share of the CPUs less its workers.

    More busy threads than cores costs far more than it gains: OpenMP's
    threads spin at every barrier, and a step on two oversubscribed cores runs
    several times slower than on one thread.
    """
    if requested:
        return requested
    return max(1, usable_cpus() // world - workers)


def stop(processes: Processes) -> None:
    if processes.world > 1 and dist.is_initialized():
        dist.destroy_process_group()


def sum_over_processes(tensors: list[torch.Tensor], processes: Processes) -> None:
    """In place: every tensor becomes its sum over all processes."""
    if processes.world > 1:
        for tensor in tensors:
            dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
