"""Data parallelism with ``torch.distributed`` for processes started by ``torchrun``.

A one-process run is the special case ``world == 1``, where every operation here is the identity, so
the trainer has one code path. Design (for PPO):

- The config's ``num_envs`` is the whole batch; process ``rank`` steps its equal slice of the
  environments (global indices ``rank * E .. rank * E + E - 1``), each environment drawing instances
  and actions from its own random stream, so the slices together are exactly a one-process run.
- Minibatches are drawn over global environment indices from a generator every process seeds alike;
  each process takes its own environments of each minibatch.
- Losses are sums over a process's samples divided by the count over all processes
  (``all_sum``), and gradients are summed over the processes (one flat all-reduce) before every
  optimiser step: each step is the one-process step on the union of the minibatches, and all
  processes keep identical weights (checked at every checkpoint).
- Rank 0 alone logs, checkpoints and runs the periodic evaluation; flags that end the run (a signal,
  the early-stopping rule) are combined over all processes so they stop at the same update.

Backend: ``nccl`` for CUDA, ``gloo`` on the CPU, chosen from the device.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Context:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    local_world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def from_environment() -> Context:
    """The process's place in a ``torchrun`` launch (world 1 without one)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Context()
    return Context(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")),
                   int(os.environ.get("LOCAL_WORLD_SIZE", str(world))))  # fmt: skip


def init(ctx: Context, device: torch.device) -> None:
    """Joins the process group (once per process)."""
    if ctx.active and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")


def shutdown(ctx: Context) -> None:
    """Leaves the process group (a process that exits inside it can abort in gloo's threads)."""
    if ctx.active and dist.is_initialized():
        dist.barrier()  # both ranks leave together: tearing gloo down while a peer still talks can abort
        dist.destroy_process_group()


def all_sum(x: torch.Tensor, ctx: Context) -> torch.Tensor:
    """The sum over processes of a tensor (differentiable: its gradient is the identity, as the
    gradients themselves are summed by ``all_sum_grads``); the tensor itself for one process."""
    if not ctx.active:
        return x
    total = x.detach().clone()
    dist.all_reduce(total)
    return x + (total - x.detach())


def all_max(x: torch.Tensor, ctx: Context) -> torch.Tensor:
    if ctx.active:
        x = x.clone()
        dist.all_reduce(x, op=dist.ReduceOp.MAX)
    return x


def all_sum_grads(params: list[torch.nn.Parameter], ctx: Context) -> None:
    """Sums the gradients over processes in one flat all-reduce (a missing gradient counts as 0)."""
    if not ctx.active:
        return
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    offset = 0
    for p in params:
        n = p.numel()
        p.grad = flat[offset : offset + n].view_as(p).clone()
        offset += n


def check_in_sync(params: list[torch.nn.Parameter], ctx: Context) -> None:
    """Raises when the processes' weights differ (they must be bit-identical)."""
    if not ctx.active:
        return
    flat = torch.cat([p.detach().reshape(-1) for p in params])
    high, low = flat.clone(), flat.clone()
    dist.all_reduce(high, op=dist.ReduceOp.MAX)
    dist.all_reduce(low, op=dist.ReduceOp.MIN)
    if not torch.equal(high, low):
        raise RuntimeError("distributed: the processes' weights differ; the run cannot continue")


def barrier(ctx: Context) -> None:
    if ctx.active:
        dist.barrier()


def gather_objects(obj, ctx: Context) -> list:
    """Every process's ``obj``, in rank order (a list of one for one process)."""
    if not ctx.active:
        return [obj]
    out = [None] * ctx.world
    dist.all_gather_object(out, obj)
    return out


def map_sharded(fn, items: list, ctx: Context) -> list:
    """``fn(items)`` computed in shards: process r takes items r, r + world, ...; every process gets
    the results of all items back in their order."""
    if not ctx.active:
        return fn(items)
    parts = gather_objects(fn(items[ctx.rank :: ctx.world]), ctx)
    out: list = [None] * len(items)
    for rank, part in enumerate(parts):
        out[rank :: ctx.world] = part
    return out
