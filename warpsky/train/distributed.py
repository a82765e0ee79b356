"""Data-parallel training over processes with ``torch.distributed`` (gloo on CPUs, NCCL on GPUs).

One process per device, launched by ``torchrun`` (which sets ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``). Every process holds the whole model and
the same optimizer, strategy and generator states; a step draws the same global batch of
photos on every process, each renders its own contiguous share of it, and then

- the gradients of every parameter (Gaussians and networks) are summed across the processes as
  one flat buffer (:meth:`World.all_reduce_grads`; the local losses are already divided by the
  global batch, so the sum is the batch mean);
- the loss terms are summed the same way, so the step guard judges the same loss everywhere;
- the screen-space gradient statistics of the density control are summed before they are added
  (:meth:`World.all_reduce_sum`), so every process clones, splits, prunes and resets the same
  Gaussians (the split samples come from the same seeded generator on every process).

The Gaussian sets and optimizer states therefore stay equal on every process without being sent.
:class:`World` with ``size`` 1 (the default) is a single process and sends nothing.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

#: how long a process waits in a collective (rank 0 evaluates, writes previews and checkpoints
#: while the others wait in the next step's first collective).
TIMEOUT = datetime.timedelta(minutes=60)


@dataclass(frozen=True)
class World:
    """This process's place among ``size`` training processes: ``rank`` (0 writes the run folder)."""

    rank: int = 0
    size: int = 1

    @property
    def is_main(self) -> bool:
        """Whether this process writes checkpoints, metrics, previews and evaluations."""
        return self.rank == 0

    def close(self) -> None:
        """Leave the process group (nothing for one process), so that its threads end before the
        interpreter does. Left to the interpreter's exit, gloo's worker thread can free a finished
        all-reduce's tensors while Python finalises, which aborts the process (SIGABRT in
        pybind11's GIL acquire, under torchrun: seen once in tests/test_train_distributed.py on
        2026-12-21, after a Ctrl-C stop)."""
        if self.size > 1 and dist.is_initialized():
            dist.destroy_process_group()

    def share(self, batch: int) -> slice:
        """The slots of a global batch of ``batch`` photos that this process renders."""
        if batch % self.size:
            raise ValueError(f"TrainConfig.batch_size ({batch}) must be a multiple of the number of processes "
                             f"({self.size}): each renders the same share of the batch (e.g. --batch-size {self.size})")
        n = batch // self.size
        return slice(self.rank * n, (self.rank + 1) * n)

    def all_reduce_sum(self, tensor: torch.Tensor) -> None:
        """Sum ``tensor`` over the processes, in place (nothing for one process)."""
        if self.size > 1:
            dist.all_reduce(tensor)

    def all_reduce_grads(self, params: list[torch.nn.Parameter]) -> None:
        """Sum the gradients of ``params`` (the same list, in the same order, on every process)
        over the processes, as one flat buffer. A parameter without a gradient counts as zero;
        it gets the summed gradient when any process had one and stays without one otherwise (as
        in one process rendering the whole batch, where Adam then leaves it alone)."""
        if self.size == 1 or not params:
            return
        ref = params[0]
        flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in params]
                         + [torch.tensor([p.grad is not None for p in params], dtype=ref.dtype, device=ref.device)])
        dist.all_reduce(flat)
        has_grad = flat[-len(params):].tolist()
        offset = 0
        for p, had in zip(params, has_grad):
            n = p.numel()
            p.grad = flat[offset: offset + n].view_as(p).clone() if had else None
            offset += n

    def any(self, flag: bool, device: torch.device) -> bool:
        """Whether ``flag`` is true on any process (every process gets the same answer)."""
        if self.size == 1:
            return flag
        t = torch.tensor([float(flag)], device=device)
        dist.all_reduce(t)
        return bool(t.item() > 0)

    def barrier(self) -> None:
        if self.size > 1:
            dist.barrier()


def world_from_env(device: str) -> tuple[World, str]:
    """The :class:`World` that ``torchrun`` describes in the environment, with the process group
    started (NCCL for a CUDA ``device``, gloo otherwise), and this process's device: ``cuda``
    becomes ``cuda:LOCAL_RANK``. Without ``WORLD_SIZE`` (or with 1): one process, ``device`` as given."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:
        return World(), device
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.device(device).type == "cuda"
    if cuda:
        if torch.device(device).index is not None:
            raise ValueError(f"--device {device}: with several processes each takes cuda:LOCAL_RANK; pass --device cuda")
        device = f"cuda:{local}"
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo", rank=rank, world_size=size, timeout=TIMEOUT,
                                **({"device_id": torch.device(device)} if cuda else {}))
    return World(rank=rank, size=size), device
