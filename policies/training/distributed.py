"""Data-parallel training across processes and machines, started by ``torchrun``.

``torchrun`` sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK`` (and the rendezvous address); a
plain ``python`` run has none of them and trains in one process.  Every process holds a full
model replica (``torch.nn.parallel.DistributedDataParallel``, gloo on CPU, nccl on CUDA) and
trains on its own shard of each global batch.

A step's randomness (diffusion noise and timesteps, augmentation, dropout) is drawn per *shard*
of the global batch from a generator seeded by (seed, step, shard), and the data order per
epoch from (seed, epoch).  So a run splits the same global batch into the same shards whether
they run in W processes or as W gradient-accumulation micro-batches of one process, and the
two give the same loss curve up to float summation order; a resumed run continues exactly.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import Sampler

BACKENDS = ("gloo", "nccl")


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands in a data-parallel run (world_size 1: not distributed)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Only the main process writes checkpoints, logs and progress bars."""
        return self.rank == 0

    def device(self, requested: str) -> torch.device:
        """The device of this process: ``cuda:LOCAL_RANK`` for a CUDA run, else ``requested``."""
        if requested.startswith("cuda") and self.distributed:
            return torch.device("cuda", self.local_rank)
        return torch.device(requested)


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"environment variable {name}={raw!r} must be an integer "
                         f"(torchrun sets it)") from None


def is_main_process() -> bool:
    """Whether this process is rank 0 of its ``torchrun`` job (or runs alone); it holds before
    and after the process group exists, for the files written around training."""
    return _env_int("RANK", 0) == 0


def init_distributed(device: str = "cpu") -> DistributedContext:
    """Join the process group that ``torchrun`` describes in the environment, if any.

    gloo serves CPU training, nccl CUDA training (one GPU per process, ``LOCAL_RANK``)."""
    world = _env_int("WORLD_SIZE", 1)
    if world < 1:
        raise ValueError(f"WORLD_SIZE must be >= 1, got {world}")
    rank, local_rank = _env_int("RANK", 0), _env_int("LOCAL_RANK", 0)
    if not 0 <= rank < world:
        raise ValueError(f"RANK={rank} is outside [0, WORLD_SIZE={world})")
    if world == 1:
        return DistributedContext()
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if backend == "nccl":
        if not torch.cuda.is_available() or not dist.is_nccl_available():
            raise RuntimeError("device cuda needs CUDA and NCCL; this torch build has "
                               f"cuda={torch.cuda.is_available()}, "
                               f"nccl={dist.is_nccl_available()}; use --device cpu (gloo)")
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world)
    return DistributedContext(rank=rank, world_size=world, local_rank=local_rank,
                              backend=backend)


def shutdown(ctx: DistributedContext) -> None:
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()


def mean_across_processes(values: torch.Tensor, ctx: DistributedContext) -> torch.Tensor:
    """The mean of ``values`` over all processes (itself in a one-process run)."""
    if not ctx.distributed:
        return values
    out = values.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / ctx.world_size


def barrier(ctx: DistributedContext) -> None:
    if ctx.distributed:
        dist.barrier()


def shard_seed(seed: int, step: int, shard: int) -> int:
    """The seed of one shard's randomness at one optimizer step (a 63-bit mix of the three)."""
    x = (seed * 0x9E3779B97F4A7C15 + step * 0xBF58476D1CE4E5B9 + shard * 0x94D049BB133111EB)
    x &= (1 << 64) - 1
    x ^= x >> 31
    return x & ((1 << 63) - 1)


def shard_generator(seed: int, step: int, shard: int) -> torch.Generator:
    """Seed torch's global generator (dropout) and return a generator for the shard's draws."""
    s = shard_seed(seed, step, shard)
    torch.manual_seed(s)
    return torch.Generator().manual_seed(s)


class ShardedBatchSampler(Sampler[list[int]]):
    """Micro-batches of this process from a seeded shuffle of the whole dataset.

    Each epoch shuffles all ``num_samples`` indices with a generator seeded by (seed, epoch)
    and cuts them into global batches of ``global_batch`` (the remainder, fewer than a batch,
    waits for a later epoch's shuffle).  A global batch is cut into ``world_size *
    accumulation`` equal shards; process ``rank`` gets shards ``rank * accumulation`` to
    ``rank * accumulation + accumulation - 1`` in turn, one micro-batch each.
    """

    def __init__(self, num_samples: int, global_batch: int, seed: int,
                 world_size: int = 1, rank: int = 0, accumulation: int = 1) -> None:
        if accumulation < 1:
            raise ValueError(f"gradient accumulation must be >= 1, got {accumulation}")
        shards = world_size * accumulation
        if global_batch < 1 or global_batch % shards:
            raise ValueError(
                f"batch size {global_batch} must be a positive multiple of world size "
                f"{world_size} x gradient accumulation {accumulation} = {shards}")
        # A dataset smaller than one batch trains on one batch of all it holds (cut to shards).
        self.global_batch = min(global_batch, num_samples - num_samples % shards)
        if self.global_batch < shards:
            raise ValueError(f"{num_samples} training samples cannot fill {shards} shards "
                             f"(world size {world_size} x accumulation {accumulation})")
        self.num_samples, self.seed = num_samples, seed
        self.world_size, self.rank, self.accumulation = world_size, rank, accumulation
        self.micro_batch = self.global_batch // shards
        self.steps_per_epoch = num_samples // self.global_batch
        self.epoch, self.skip_steps = 0, 0

    def set_epoch(self, epoch: int, skip_steps: int = 0) -> None:
        """Iterate epoch ``epoch`` from its step ``skip_steps`` on (to resume mid-epoch)."""
        self.epoch, self.skip_steps = epoch, skip_steps

    def shards_of_rank(self) -> range:
        return range(self.rank * self.accumulation, (self.rank + 1) * self.accumulation)

    def __iter__(self) -> Iterator[list[int]]:
        order = torch.randperm(self.num_samples,
                               generator=torch.Generator().manual_seed(self.seed + self.epoch))
        for step in range(self.skip_steps, self.steps_per_epoch):
            start = step * self.global_batch
            for shard in self.shards_of_rank():
                lo = start + shard * self.micro_batch
                yield order[lo:lo + self.micro_batch].tolist()

    def __len__(self) -> int:
        return (self.steps_per_epoch - self.skip_steps) * self.accumulation
