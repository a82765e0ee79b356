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


def test_probe_flags_exactly_the_non_finite_gradients(device):
    """probe's flag is set exactly when an element of a gradient present is NaN or infinite: a
    gradient of huge finite values (whose float32 square sum would overflow) passes, NaN and inf
    do not, gradients that are None are left out, and the gradients keep their values; judge
    names the first parameter at fault. On every device (CUDA's fused check is its own kernel),
    the non-contiguous gradient among them."""
    params = {name: torch.nn.Parameter(torch.zeros(4, device=device)) for name in ("big", "nan", "inf", "none")}
    params["big"].grad = torch.full((4,), 3e38, device=device)
    params["nan"].grad = torch.tensor([0.0, float("nan"), 0.0, 0.0], device=device)
    params["inf"].grad = torch.tensor([[0.0, 0.0], [0.0, -float("inf")], [0.0, 0.0], [0.0, 0.0]], device=device)[:, 1]
    assert not params["inf"].grad.is_contiguous()
    before = {name: p.grad.clone() for name, p in params.items() if p.grad is not None}
    names, values = StepGuard.probe(torch.tensor(2.5, device=device), params.items())
    assert names == ["loss", "gradients"]
    assert [(x.dtype, x.shape) for x in values] == [(torch.float64, (1,)), (torch.float64, (1,))]
    assert torch.cat(values).tolist() == [2.5, 1.0]
    for name, g in before.items():
        torch.testing.assert_close(params[name].grad, g, rtol=0, atol=0, equal_nan=True)
    _, finite = StepGuard.probe(torch.tensor(2.5, device=device), [("big", params["big"]), ("none", params["none"])])
    assert torch.cat(finite).tolist() == [2.5, 0.0]
    for alone in ("nan", "inf"):
        _, flagged = StepGuard.probe(torch.tensor(2.5, device=device), [("big", params["big"]), (alone, params[alone])])
        assert torch.cat(flagged).tolist() == [2.5, 1.0], alone
    guard = StepGuard()
    assert guard.judge(7, names, torch.cat(values).tolist(), params.items()).action == "skip"
    assert guard.events == [{"step": 7, "event": "skip", "non_finite": "nan"}]
    assert all(p.grad is None for p in params.values())


def test_probe_checks_gradients_of_every_dtype():
    """Gradients of two dtypes (the fused check takes one a call): a NaN in the float64 one is
    found, and named."""
    a, b = torch.nn.Parameter(torch.zeros(3)), torch.nn.Parameter(torch.zeros(2, dtype=torch.float64))
    a.grad, b.grad = torch.ones(3), torch.tensor([1.0, float("nan")], dtype=torch.float64)
    names, values = StepGuard.probe(torch.tensor(1.0), [("a", a), ("b", b)])
    assert torch.cat(values).tolist() == [1.0, 1.0]
    guard = StepGuard()
    assert guard.judge(0, names, torch.cat(values).tolist(), [("a", a), ("b", b)]).action == "skip"
    assert guard.events[-1]["non_finite"] == "b"
