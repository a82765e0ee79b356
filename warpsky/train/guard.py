"""Numerical guard of the training loop: non-finite losses or gradients never reach the
parameters, and a run that keeps failing goes back to its last good state, saying so.

Per step, after ``backward()`` and before the optimizers step, the guard looks at the loss and
every gradient: :meth:`StepGuard.probe` queues, on the device, two values: the loss (float64)
and a flag that one fused check over all the gradients sets where any element is not finite
(torch's ``_amp_foreach_non_finite_check_and_unscale_``, which ``torch.amp.GradScaler`` uses,
with a scale of 1: a few launches in all, where a norm per gradient and their stack cost about
0.3 ms of host time a method step on an H200, 2026-12-25); :meth:`StepGuard.judge` reads them
once they are on the host (the trainer reads them with its loss terms, in the step's one read
back) and, only when the flag is set, looks for the first gradient at fault to name it;
:meth:`StepGuard.check` does both:

- all finite: the step goes ahead ("ok"); every ``snapshot_every`` good steps the caller is
  asked to keep a snapshot (:attr:`Verdict.snapshot`);
- not finite: the gradients are dropped and the step is skipped ("skip");
- ``max_bad_in_row`` skipped steps in a row: the caller restores the last snapshot
  ("rollback"); after ``max_rollbacks`` rollbacks the guard raises :class:`TrainingDiverged`
  rather than loop for ever.

Every skip and rollback is recorded in :attr:`StepGuard.events` (step, what, where) for the
metrics file and the progress bar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable

import torch


class TrainingDiverged(RuntimeError):
    """Training produced non-finite values again and again, even after rolling back."""


@dataclass(frozen=True)
class Verdict:
    """What the caller does with this step: action is "ok", "skip" or "rollback"; snapshot
    asks it to keep the current state as the last good one (only with "ok")."""

    action: str
    snapshot: bool = False


@dataclass
class StepGuard:
    max_bad_in_row: int = 3
    max_rollbacks: int = 5
    snapshot_every: int = 100
    events: list[dict] = field(default_factory=list)
    bad_in_row: int = 0
    rollbacks: int = 0
    good_steps: int = 0

    @staticmethod
    def probe(loss: torch.Tensor,
              named_params: Iterable[tuple[str, torch.Tensor]]) -> tuple[list[str], list[torch.Tensor]]:
        """(names, values): ``["loss", "gradients"]`` and, as float64 tensors on the device for
        the caller to read back with its own values in one ``torch.cat``, the loss [1] and [1]
        a flag, 1 where an element of a gradient present is NaN or infinite, else 0 (also 0
        with no gradient). No host sync; the gradients keep their values (multiplied by 1)."""
        grads = [p.grad for _, p in named_params if p.grad is not None]
        found = loss.new_zeros(1, dtype=torch.float32)
        one = found.new_ones(1)
        by_dtype: dict[torch.dtype, list[torch.Tensor]] = {}
        for g in grads:
            by_dtype.setdefault(g.dtype, []).append(g)
        for group in by_dtype.values():  # the fused check takes one dtype a call
            torch._amp_foreach_non_finite_check_and_unscale_(group, found, one)
        return ["loss", "gradients"], [loss.detach().reshape(1).double(), found.double()]

    def judge(self, step: int, names: list[str], values: list[float],
              named_params: Iterable[tuple[str, torch.Tensor]]) -> Verdict:
        """Judge one step (module doc) from the host ``values`` of :meth:`probe`'s ``names``. A
        non-finite gradient is named by its parameter (found then, with a host sync a gradient).
        On "skip"/"rollback" the gradients of ``named_params`` are set to None, so no optimizer
        moves with them."""
        named_params = list(named_params)
        bad = None
        for name, v in zip(names, values):
            if name == "gradients" and v != 0:
                bad = next((n for n, p in named_params if p.grad is not None and not bool(torch.isfinite(p.grad).all())),
                           "gradients")
            elif name != "gradients" and not math.isfinite(v):
                bad = name
            if bad is not None:
                break
        if bad is None:
            self.bad_in_row = 0
            self.good_steps += 1
            return Verdict("ok", snapshot=self.good_steps % self.snapshot_every == 1)
        for _, p in named_params:
            p.grad = None
        self.bad_in_row += 1
        if self.bad_in_row < self.max_bad_in_row:
            self.events.append({"step": step, "event": "skip", "non_finite": bad})
            return Verdict("skip")
        self.rollbacks += 1
        self.bad_in_row = 0
        if self.rollbacks > self.max_rollbacks:
            raise TrainingDiverged(f"step {step}: non-finite {bad} after {self.max_rollbacks} rollbacks to the last good "
                                   "state; lower the learning rates or check the input photos")
        self.events.append({"step": step, "event": "rollback", "non_finite": bad})
        return Verdict("rollback")

    def check(self, step: int, loss: torch.Tensor, named_params: Iterable[tuple[str, torch.Tensor]]) -> Verdict:
        """:meth:`probe` and :meth:`judge` with their own host sync."""
        named = list(named_params)
        names, values = self.probe(loss, named)
        return self.judge(step, names, torch.cat(values).tolist(), named)

    def state_dict(self) -> dict:
        return {"events": list(self.events), "bad_in_row": self.bad_in_row, "rollbacks": self.rollbacks,
                "good_steps": self.good_steps}

    def load_state_dict(self, state: dict) -> None:
        self.events = list(state["events"])
        self.bad_in_row, self.rollbacks, self.good_steps = state["bad_in_row"], state["rollbacks"], state["good_steps"]
