"""An emulated CUDA graph capture on the CPU, so that the tests of warpsky/train/graphs.py run
the graphs' own code (GraphedModule's capture, replays, row padding, gradient delivery, the
trainer's use of them) where no GPU is, as CI is.

:func:`emulate` (with pytest's ``monkeypatch``) replaces what graphs.py takes from
``torch.cuda`` (``CUDAGraph``, ``graph``, ``Stream``, ``stream``, ``current_stream``) and the
predicate ``captures_on``. Inside an emulated capture every aten op (below autograd, so a
backward's ops too) and every ``wp.launch`` is recorded with its arguments and outputs; a replay
runs them again in order on the same tensors, as a CUDA graph replays its kernels on the same
memory:

- an op that writes into an argument (``copy_``, ``add_``, the fused optimisers) runs again;
- an op whose output views an argument (``view``, ``t``, ``detach``) is not run: its recorded
  output views the same memory, which the other ops refresh; nor one that changes a tensor's
  shape or strides in place (``unsqueeze_``, ``as_strided_``): the recorded tensor has them;
- the ``empty`` factories are not run (a CUDA graph's allocation hands back the same memory as
  it was left);
- any other op runs again and its result is copied into its recorded output's memory (in the
  geometry it had when recorded).

What the emulation cannot show: a capture's refusals (host data, host reads: the CPU tests look
for those with a dispatch mode of their own), streams and their order, and CUDA's own kernels.
"""

from __future__ import annotations

import contextlib

import torch
import warp as wp
from torch.utils._python_dispatch import TorchDispatchMode, _disable_current_modes
from torch.utils._pytree import tree_leaves

import warpsky.train.graphs as graphs

_EMPTY = {torch.ops.aten.empty.memory_format, torch.ops.aten.empty_strided.default, torch.ops.aten.empty_like.default,
          torch.ops.aten.new_empty.default, torch.ops.aten.new_empty_strided.default}


def _replayed_as(func) -> str | None:
    """How a replay runs the aten op ``func`` (module doc): "run" (it writes into an argument),
    "copy" (its result copied into its recorded output) or None (not at all: an ``empty``, a
    view of an argument, a change of a shape in place)."""
    writes = any(a.alias_info is not None and a.alias_info.is_write for a in func._schema.arguments)
    views = any(r.alias_info is not None for r in func._schema.returns)
    if func in _EMPTY or torch.Tag.inplace_view in func.tags or (views and not writes):
        return None
    return "run" if writes else "copy"


class _Recording(TorchDispatchMode):
    """Appends each aten op run under it that a replay runs to ``events``: ("run", func, args,
    kwargs, None) or ("copy", func, args, kwargs, [(output, size, stride, storage offset)])."""

    def __init__(self, events: list):
        super().__init__()
        self.events = events

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        how = _replayed_as(func)
        if how == "copy":  # each output with its geometry now: a later op may change it in place (squeeze_)
            geometry = [(t, t.size(), t.stride(), t.storage_offset()) for t in tree_leaves(out)
                        if isinstance(t, torch.Tensor)]
            self.events.append(("copy", func, args, kwargs, geometry))
        elif how == "run":
            self.events.append(("run", func, args, kwargs, None))
        return out


class EmulatedGraph:
    """``torch.cuda.CUDAGraph``'s interface: the events of its capture, run again by
    :meth:`replay`."""

    def __init__(self):
        self.events: list = []
        self.replays = 0

    def pool(self):
        return None

    def replay(self) -> None:
        """Run the capture's events again; dispatch modes outside (an op counter) see none of
        them, as a CUDA graph's replay is one launch."""
        with torch.no_grad(), _disable_current_modes():
            for how, func, args, kwargs, geometry in self.events:
                if how == "run":
                    func(*args, **kwargs)
                    continue
                fresh = [t for t in tree_leaves(func(*args, **kwargs)) if isinstance(t, torch.Tensor)]
                for (recorded, size, stride, offset), value in zip(geometry, fresh, strict=True):
                    recorded.as_strided(size, stride, offset).copy_(value)
        self.replays += 1


class _Stream:
    """``torch.cuda.Stream``'s interface, ordering nothing (the CPU runs in order)."""

    def __init__(self, *args, **kwargs):
        pass

    def wait_stream(self, other) -> None:
        pass


@contextlib.contextmanager
def _capture(graph: EmulatedGraph, pool=None, stream=None):
    """``torch.cuda.graph``'s interface: the block runs, its aten ops and Warp launches
    recorded into ``graph`` (a CUDA capture records without running)."""
    launch = wp.launch

    def recorded_launch(*args, **kwargs):
        graph.events.append(("run", launch, args, kwargs, None))
        return launch(*args, **kwargs)

    wp.launch = recorded_launch
    try:
        with _Recording(graph.events):
            yield
    finally:
        wp.launch = launch


def emulate(monkeypatch) -> None:
    """Make warpsky.train.graphs capture on the CPU through the emulation, for one test."""
    monkeypatch.setattr(torch.cuda, "CUDAGraph", EmulatedGraph)
    monkeypatch.setattr(torch.cuda, "graph", _capture)
    monkeypatch.setattr(torch.cuda, "Stream", _Stream)
    monkeypatch.setattr(torch.cuda, "stream", lambda stream: contextlib.nullcontext())
    monkeypatch.setattr(torch.cuda, "current_stream", lambda *args: _Stream())
    monkeypatch.setattr(graphs, "captures_on", lambda device: True)
