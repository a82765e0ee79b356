"""The training guard: non-finite steps are skipped, repeated ones roll back, endless ones stop."""

import pytest
import torch

from warpsky.train.guard import StepGuard, TrainingDiverged, Verdict


def step(guard, k, w, opt, poison: bool):
    """One step of fitting w to 3; ``poison`` makes the loss NaN."""
    loss = ((w - 3.0) ** 2).sum() * (float("nan") if poison else 1.0)
    loss.backward()
    v = guard.check(k, loss, [("w", w)])
    if v.action == "ok":
        opt.step()
    opt.zero_grad(set_to_none=True)
    return v


def test_skip_keeps_parameters_and_records_the_step():
    w = torch.nn.Parameter(torch.zeros(2))
    opt = torch.optim.SGD([w], lr=0.1)
    guard = StepGuard(max_bad_in_row=3, snapshot_every=2)
    assert [step(guard, k, w, opt, False) for k in range(2)] == [Verdict("ok", snapshot=True), Verdict("ok")]
    before = w.detach().clone()
    v = step(guard, 2, w, opt, True)
    assert v.action == "skip" and torch.equal(w.detach(), before) and w.grad is None
    assert guard.events == [{"step": 2, "event": "skip", "non_finite": "loss"}]
    assert step(guard, 3, w, opt, False).action == "ok" and guard.bad_in_row == 0


def test_snapshots_every_n_good_steps():
    w = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([w], lr=0.1)
    guard = StepGuard(snapshot_every=3)
    asks = [step(guard, k, w, opt, False).snapshot for k in range(7)]
    assert asks == [True, False, False, True, False, False, True]


def test_non_finite_gradient_is_named():
    w = torch.nn.Parameter(torch.ones(1))
    guard = StepGuard()
    loss = torch.sqrt(w - 1.0).sum()  # finite loss 0, infinite gradient at 0
    loss.backward()
    assert guard.check(5, loss, [("w", w)]).action == "skip"
    assert guard.events[-1] == {"step": 5, "event": "skip", "non_finite": "w"}


def test_rollback_after_repeated_failures_then_divergence():
    w = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([w], lr=0.1)
    guard = StepGuard(max_bad_in_row=2, max_rollbacks=1)
    assert [step(guard, k, w, opt, True).action for k in range(3)] == ["skip", "rollback", "skip"]
    assert [e["event"] for e in guard.events] == ["skip", "rollback", "skip"]
    with pytest.raises(TrainingDiverged, match="step 3: non-finite loss after 1 rollbacks"):
        step(guard, 3, w, opt, True)


def test_state_round_trip():
    g = StepGuard()
    g.events.append({"step": 1, "event": "skip", "non_finite": "loss"})
    g.bad_in_row, g.rollbacks, g.good_steps = 1, 2, 3
    h = StepGuard()
    h.load_state_dict(g.state_dict())
    assert h.state_dict() == g.state_dict()
