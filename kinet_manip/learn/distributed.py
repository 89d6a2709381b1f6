"""Data-parallel training under torchrun: DistributedDataParallel, gloo on CPU and nccl on GPU.

    torchrun --nproc_per_node 2 -m kinet_manip.train --data D --out RUN --batch-size 32

torchrun sets RANK, WORLD_SIZE and LOCAL_RANK; without them training is a single process and this
module changes nothing. Every process takes its share of each global batch (batch_size / world
size samples), DDP averages the gradients, and process 0 alone writes checkpoints, metrics and
validation; the logged losses are averaged over processes, i.e. those of the global batch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from torch import nn

from kinet_manip.errors import ConfigError


@dataclass
class Context:
    """Where this process stands: rank, world size, the device it owns."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def shard(self, batch: list[int]) -> list[int]:
        """This process's samples of a global batch: a contiguous share, so that the runs of consecutive
        pushes a batch is made of (TrainConfig.window) stay whole when the share is a multiple of them."""
        if not self.active:
            return batch
        n = len(batch) // self.world
        return batch[self.rank * n : (self.rank + 1) * n]

    def barrier(self) -> None:
        if self.active:
            torch.distributed.barrier()

    def mean(self, values: dict[str, float]) -> dict[str, float]:
        """The per-process values averaged over processes (the global batch's, for equal shards)."""
        if not self.active or not values:
            return values
        keys = sorted(values)
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
        torch.distributed.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist())}

    def any(self, flag: bool) -> bool:
        """True on every process if it is True on any (e.g. one process hit the time limit)."""
        if not self.active:
            return flag
        t = torch.tensor([1.0 if flag else 0.0])
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return bool(t.item() > 0)

    def from_main(self, value: float) -> float:
        """Process 0's `value` on every process (e.g. its validation score, so all agree on best.pt)."""
        if not self.active:
            return value
        t = torch.tensor([value], dtype=torch.float64)
        torch.distributed.broadcast(t, src=0)
        return float(t.item())

    def close(self) -> None:
        if self.active and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def from_environment(device: str, batch_size: int) -> Context:
    """The torchrun context (process group started: nccl for cuda, else gloo), or a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Context()
    ctx = Context(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))
    if batch_size % world:
        raise ConfigError(
            f"batch_size {batch_size} must divide evenly among the {world} processes (torchrun --nproc_per_node)"
        )
    cuda = device in ("cuda", "auto") and torch.cuda.is_available()
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if cuda else "gloo")
    if cuda:
        torch.cuda.set_device(ctx.local_rank)
    return ctx


class LossStep(nn.Module):
    """A model's training_losses as forward, so DDP sees (and synchronises) the step."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, torch.Tensor]):
        return self.model.training_losses(batch)


def wrap(model: nn.Module, ctx: Context, device: torch.device) -> nn.Module:
    """The module the trainer steps through: DDP around LossStep when distributed, else LossStep."""
    step = LossStep(model)
    if not ctx.active:
        return step
    ids = [device.index] if device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(step, device_ids=ids)
