"""Numerical guard of the training loop: non-finite losses or gradients never reach the
parameters, and a run that keeps failing goes back to its last good state, saying so.

Per step, after ``backward()`` and before the optimizers step, the guard looks at the loss and
every gradient: :meth:`StepGuard.probe` queues, on the device, one float64 value per tensor
(the loss, and each gradient's L2 norm accumulated in float64, which is finite exactly when
every element is, float32 values being far below float64's range), and :meth:`StepGuard.judge`
reads them once they are on the host (the trainer reads them with its loss terms, in the step's
one read back); :meth:`StepGuard.check` does both:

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
        """(names, values): "loss" and the loss, then the name and the float64 L2 norm of every
        gradient present (G of them); the values as float64 tensors on the device, the loss
        [1] (a view of a float64 loss) and the norms [G] (when G > 0), for the caller to read
        back with its own values in one ``torch.cat``. No host sync: one fused norm launch for
        all gradients and their stack."""
        named = [(name, p.grad) for name, p in named_params if p.grad is not None]
        values = [loss.detach().reshape(1).double()]
        if named:
            values.append(torch.stack(torch._foreach_norm([g for _, g in named], 2, dtype=torch.float64)))
        return ["loss", *(name for name, _ in named)], values

    def judge(self, step: int, names: list[str], values: list[float],
              named_params: Iterable[tuple[str, torch.Tensor]]) -> Verdict:
        """Judge one step (module doc) from the host ``values`` of :meth:`probe`'s ``names``. On
        "skip"/"rollback" the gradients of ``named_params`` are set to None, so no optimizer moves
        with them."""
        bad = next((name for name, v in zip(names, values) if not math.isfinite(v)), None)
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
