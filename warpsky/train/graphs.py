"""CUDA graphs of the networks' fixed-size parts for the training step (issue 14).

The method's step on a GPU is bound by the host: about 550 kernel launches a step against 7-8
ms of kernels (docs/benchmarks.md). Two of its parts take inputs of one size at every step:
the neural sky (l_s [1, E] -> C_sky [1, 6, 3, L, L]) and the fine sky encoder ((l_s [1, E],
C_sky) -> l_sf [1, E + code]). :func:`capture_sky_parts` captures each once, forward and
backward, with torch's :func:`torch.cuda.make_graphed_callables`; a step then replays one graph
where eager PyTorch launched each of their ops (about 57 of the step's compute ops: the
matrix products, activations, convolutions and their backward; docs/benchmarks.md).

What keeps a replay right (tests/test_graphs.py checks values and gradients against the eager
modules on CUDA, over optimiser steps):

- **One replay of each graph between two optimiser steps.** A graphed backward hands autograd
  its static gradient buffers, which the next replay overwrites (torch's documented behaviour;
  pytorch/pytorch issue 181723), so two replays before an optimiser step would lose the first
  one's gradients. The trainer captures only where a process renders one photo a step, and
  clears the gradients (``set_to_none``) after each step.
- **Only in the training step.** The outputs are static buffers too, overwritten by the next
  replay, so :meth:`SkyAwareModel.parts <warpsky.models.SkyAwareModel.parts>` routes the calls to
  the graphs only inside the trainer's appearance; evaluations, previews and renders (which may
  keep several appearances at once) run the eager modules.
- **The same parameter tensors.** A graph reads the parameters at the addresses it captured;
  loading a state copies into them (``nn.Module.load_state_dict``), nothing replaces them.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn

from warpsky.models import SkyAwareModel


class _Call(nn.Module):
    """Calls ``part`` (registered, so its parameters are this module's): torch patches this
    wrapper's ``forward`` with the graph, so the part itself stays eager for everyone else."""

    def __init__(self, part: nn.Module):
        super().__init__()
        self.part = part

    def forward(self, *args: torch.Tensor) -> torch.Tensor:
        return self.part(*args)


def capture_sky_parts(networks: SkyAwareModel, warmup: int = 3) -> dict[str, Callable[..., torch.Tensor]]:
    """Graphed callables of ``networks``' parts of fixed size, on its CUDA device: ``"sky"``
    (l_s [1, sky_embedding_dim] -> C_sky [1, 6, 3, L, L]) and, where the model has it,
    ``"fine_sky"`` ((l_s, C_sky) -> l_sf), for :meth:`SkyAwareModel.parts`; {} without a sky
    module. Each takes one image's inputs; ``warmup`` eager iterations run before the capture
    (no parameter or gradient changes: torch computes them with ``autograd.grad``)."""
    if networks.sky is None:
        return {}
    weight = next(networks.parameters())
    if weight.device.type != "cuda":
        raise ValueError(f"CUDA graphs need the networks on a CUDA device, they are on {weight.device}")
    like = dict(device=weight.device, dtype=weight.dtype)
    # l_s has a gradient exactly when photo encoders make it (without them it is [1, 0] zeros)
    grad = networks.photo_encoders
    names, parts = ["sky"], [_Call(networks.sky)]
    samples = [(torch.zeros(1, networks.sky_embedding_dim, **like, requires_grad=grad),)]
    if networks.fine_sky is not None:
        L = networks.sky.size
        names.append("fine_sky")
        parts.append(_Call(networks.fine_sky))
        samples.append((torch.zeros(1, networks.sky_embedding_dim, **like, requires_grad=grad),
                        torch.full((1, 6, 3, L, L), 0.5, **like, requires_grad=True)))
    # one pool for both, captured in the order a step calls them (the sky, then the fine encoder)
    graphed = torch.cuda.make_graphed_callables(tuple(parts), tuple(samples), num_warmup_iters=warmup)
    return dict(zip(names, graphed))
