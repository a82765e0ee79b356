"""Numerical guard of the training loop: non-finite losses or gradients never reach the
parameters, and a run that keeps failing goes back to its last good state, saying so.

Per step, after ``backward()`` and before the optimizers step, :meth:`StepGuard.check` looks at
the loss and every gradient:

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

    def check(self, step: int, loss: torch.Tensor, named_params: Iterable[tuple[str, torch.Tensor]]) -> Verdict:
        """Judge one step (see the module doc). On "skip"/"rollback" the gradients of
        ``named_params`` are set to None, so no optimizer moves with them."""
        named = list(named_params)
        # every finiteness test on the device, then one host sync for them all
        checked = [("loss", loss)] + [(name, p.grad) for name, p in named if p.grad is not None]
        finite = torch.stack([torch.isfinite(t).all() for _, t in checked]).tolist()
        bad = next((name for (name, _), ok in zip(checked, finite) if not ok), None)
        if bad is None:
            self.bad_in_row = 0
            self.good_steps += 1
            return Verdict("ok", snapshot=self.good_steps % self.snapshot_every == 1)
        for _, p in named:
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

    def state_dict(self) -> dict:
        return {"events": list(self.events), "bad_in_row": self.bad_in_row, "rollbacks": self.rollbacks,
                "good_steps": self.good_steps}

    def load_state_dict(self, state: dict) -> None:
        self.events = list(state["events"])
        self.bad_in_row, self.rollbacks, self.good_steps = state["bad_in_row"], state["rollbacks"], state["good_steps"]
