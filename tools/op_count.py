"""Torch ops (and Warp launches) that a call dispatches, grouped by the warpsky function that
issued them, forward and backward apart: the measure of a step's host cost that needs no GPU (on
CUDA each op is at least one launch and 10-30 us of host time). ``tools/bench_train.py
--count-ops N`` counts N training steps with it.

Every aten op that reaches the dispatcher (``TorchDispatchMode``) is counted once, in the phase
it ran in: ``forward`` (before a step's last ``Tensor.backward``), ``backward`` (inside one) and
``after`` (after the last: the guard, the optimizers, the densification). An op is charged to
the innermost frame of warpsky's own code (``warpsky/`` or ``kernels/``) on the stack; a
backward op to that frame of the *forward* code that made its autograd node (anomaly mode
records each node's forward stack), so that a forward function and the backward it causes
share a row. Ops are split into "meta" (no data touched: views, detaches, the profiler's
records that ``Optimizer.step`` makes), "alloc" (``aten.empty*``, which launch nothing) and the
rest ("compute": what launches kernels).
"""

from __future__ import annotations

import contextlib
import re
import sys
from collections import Counter
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

ROOT = Path(__file__).resolve().parents[1]
OURS = tuple(str(ROOT / d) + "/" for d in ("warpsky", "kernels"))
PHASES = ("forward", "backward", "after")
KINDS = ("compute", "meta", "alloc")
_FRAME = re.compile(r'File "([^"]+)", line \d+, in (\S+)')


def _ours(filename: str) -> bool:
    return filename.startswith(OURS)


def _where(filename: str, function: str) -> str:
    return f"{Path(filename).relative_to(ROOT)}:{function}"


def _live_site() -> str:
    """The innermost warpsky frame of the current Python stack, as "path:function"."""
    f = sys._getframe(2)
    while f is not None:
        if _ours(f.f_code.co_filename):
            return _where(f.f_code.co_filename, f.f_code.co_name)
        f = f.f_back
    return "(outside warpsky)"


def _node_site(node) -> str:
    """The innermost warpsky frame of the forward stack that made autograd node ``node``."""
    for line in reversed(node.metadata.get("traceback_", [])):
        m = _FRAME.search(line)
        if m and _ours(m.group(1)):
            return _where(m.group(1), m.group(2))
    return f"(engine: {type(node).__name__})"


def op_kind(func) -> str:
    """"meta", "alloc" or "compute" for an aten OpOverload (module doc)."""
    name = func.name()
    if func.is_view or name in ("aten::detach", "aten::alias", "aten::lift_fresh") or name.startswith("profiler::"):
        return "meta"
    if name.startswith("aten::empty") or name == "aten::new_empty":
        return "alloc"
    return "compute"


class OpCounter(TorchDispatchMode):
    """Counts of (phase, site, kind, op name) over the calls made under :meth:`count`, and of
    Warp launches as (phase, site, "warp", kernel name)."""

    def __init__(self):
        super().__init__()
        self.events: list[tuple[str, str, str, str]] = []
        self._in_backward = 0
        self._last_backward_end = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.events.append((*self._phase_site(), op_kind(func), func.name()))
        return func(*args, **(kwargs or {}))

    def _phase_site(self) -> tuple[str, str]:
        node = torch._C._current_autograd_node()
        if node is not None:
            return "backward", _node_site(node)
        return ("backward" if self._in_backward else "forward"), _live_site()

    def _launch(self, launch):
        def counted(kernel, *args, **kwargs):
            phase, site = self._phase_site()
            self.events.append((phase, site, "warp", getattr(kernel, "key", str(kernel))))
            return launch(kernel, *args, **kwargs)
        return counted

    def _backward(self, backward):
        def counted(*args, **kwargs):
            self._in_backward += 1
            try:
                return backward(*args, **kwargs)
            finally:
                self._in_backward -= 1
                self._last_backward_end = len(self.events)
        return counted

    @contextlib.contextmanager
    def count(self):
        """Count what runs inside; ops of a call after its last backward become "after"."""
        import warp

        saved = warp.launch, warp.launch_tiled, torch.Tensor.backward
        start = len(self.events)
        self._last_backward_end = start
        warp.launch, warp.launch_tiled = self._launch(saved[0]), self._launch(saved[1])
        torch.Tensor.backward = self._backward(saved[2])
        try:
            with torch.autograd.set_detect_anomaly(True, check_nan=False), self:
                yield self
        finally:
            warp.launch, warp.launch_tiled, torch.Tensor.backward = saved
        for i in range(self._last_backward_end, len(self.events)):
            if self.events[i][0] == "forward":
                self.events[i] = ("after", *self.events[i][1:])

    def totals(self, steps: int = 1) -> dict[tuple[str, str], float]:
        """Events per call by (phase, kind)."""
        return {k: n / steps for k, n in Counter((p, k) for p, _, k, _ in self.events).items()}

    def table(self, steps: int = 1, top: int = 30, ops_per_site: int = 6) -> str:
        """The totals per call, then the ``top`` sites by their torch ops per call (forward,
        backward, after; compute / all), each with its most frequent ops."""
        lines = [f"torch ops per call ({steps} calls counted): compute / all (with views, detaches, empties)"]
        t = self.totals(steps)
        for phase in PHASES:
            compute, every = t.get((phase, "compute"), 0), sum(t.get((phase, k), 0) for k in KINDS)
            lines.append(f"  {phase:9s} {compute:7.1f} / {every:7.1f}   warp launches {t.get((phase, 'warp'), 0):5.1f}")
        compute = sum(t.get((p, "compute"), 0) for p in PHASES)
        every = sum(t.get((p, k), 0) for p in PHASES for k in KINDS)
        lines.append(f"  {'total':9s} {compute:7.1f} / {every:7.1f}   warp launches "
                     f"{sum(t.get((p, 'warp'), 0) for p in PHASES):5.1f}")
        per_site = Counter((s, p, k == "compute") for p, s, k, _ in self.events if k != "warp")
        sites = Counter(s for p, s, k, _ in self.events if k != "warp")
        lines += ["", f"{'site':64s} {'fwd':>11s} {'bwd':>11s} {'after':>11s}   (compute / all per call)"]
        for site, _ in sites.most_common(top):
            cells = []
            for phase in PHASES:
                c, a = per_site[(site, phase, True)], per_site[(site, phase, True)] + per_site[(site, phase, False)]
                cells.append(f"{c / steps:5.0f}/{a / steps:<5.0f}")
            ops = Counter(f"{op.removeprefix('aten::')}{'*' if p == 'backward' else ''}"
                          for p, s, k, op in self.events if s == site and k == "compute")
            lines.append(f"{site[:64]:64s} {' '.join(cells)}")
            lines.append("      " + ", ".join(f"{op} {n / steps:g}" for op, n in ops.most_common(ops_per_site)))
        return "\n".join(lines) + "\n"


def count_ops(step, steps: int = 1, top: int = 30) -> str:
    """The op table (:meth:`OpCounter.table`) of ``steps`` calls of ``step()``."""
    counter = OpCounter()
    for _ in range(steps):
        with counter.count():
            step()
    return counter.table(steps, top)
