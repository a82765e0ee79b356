"""Gaussians from the sparse points of a scene, their optimizers and learning rates.

Parameter dict (:class:`warpsky.model.SplatModel`'s ``params``, the layout of
:mod:`warpsky.strategy.ops`, every entry [N, ...] float32):
``means`` [N,3] world units, ``quats`` [N,4] (w,x,y,z), ``scales`` [N,3] LOG standard deviations,
``opacities`` [N] LOGITS, ``sh0`` [N,1,3] SH DC, ``shN`` [N,K-1,3] higher SH bands (K = (d+1)^2),
and, when the model has them, ``features`` [N,D] (the per-Gaussian feature F).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from warpsky.models.appearance import SH_C0

#: Adam's eps for the Gaussians (3DGS uses 1e-15: gradients of far-away Gaussians are tiny).
ADAM_EPS = 1e-15


def nearest_neighbour_distance(points: torch.Tensor, k: int = 3) -> torch.Tensor:
    """sqrt of the mean squared distance of each point [N,3] to its ``k`` nearest others -> [N]
    (world units; 3DGS's initial scale), on the points' device and dtype. Fewer than ``k`` others:
    all of them; a lone point gets 1. A duplicate point is another point at distance 0 (the result
    is then clamped at 1e-7). A KD-tree (scipy's cKDTree, in float64 on the CPU): O(N log N)."""
    from scipy.spatial import cKDTree

    n = points.shape[0]
    k = min(k, n - 1)
    if k < 1:
        return torch.ones(n, dtype=points.dtype, device=points.device)
    xyz = points.detach().cpu().double().numpy()
    # k + 1 neighbours: each point finds itself at distance 0 (or a duplicate of itself, the same
    # distance), so dropping the first column leaves the distances to its k nearest others
    dist, _ = cKDTree(xyz).query(xyz, k=k + 1, workers=-1)
    mean_d2 = torch.from_numpy((dist[:, 1:] ** 2).mean(1))
    return mean_d2.clamp_min(1e-14).sqrt().to(device=points.device, dtype=points.dtype)


def init_gaussians(points: torch.Tensor, colors: torch.Tensor, sh_degree: int, opacity: float,
                   features: torch.Tensor | None) -> dict[str, nn.Parameter]:
    """Parameters (module doc) for Gaussians at ``points`` [N,3] with colours ``colors`` [N,3]
    in [0,1]: isotropic, of the nearest-neighbour scale, identity rotation, opacity ``opacity``,
    SH DC = (colour - 0.5) / C0 and zero higher bands up to ``sh_degree``; ``features`` [N,D] or None."""
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"the scene has no sparse points to start from (points {tuple(points.shape)})")
    n = points.shape[0]
    params = {
        "means": points.clone(),
        "quats": torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, 1).to(points),
        "scales": nearest_neighbour_distance(points).log()[:, None].repeat(1, 3),
        "opacities": torch.full((n,), math.log(opacity / (1 - opacity))).to(points),
        "sh0": ((colors.to(points) - 0.5) / SH_C0)[:, None, :],
        "shN": points.new_zeros(n, (sh_degree + 1) ** 2 - 1, 3),
    }
    if features is not None:
        params["features"] = features.to(points).clone()
    return {k: nn.Parameter(v.contiguous()) for k, v in params.items()}


def batch_adam(batch: int) -> tuple[float, float, tuple[float, float]]:
    """How Adam changes for ``batch`` photos a step (all processes together), gsplat's rule for
    batches (its simple_trainer): (learning-rate factor sqrt(batch), eps factor 1 / sqrt(batch),
    betas (1 - batch (1 - 0.9), 1 - batch (1 - 0.999))). One photo: (1, 1, (0.9, 0.999)) exactly.
    The betas keep the moments' memory about as many photos long as at one photo a step; from 10
    photos on beta1 would reach 0, so such batches are refused."""
    if batch < 1:
        raise ValueError(f"the batch must hold at least one photo, got {batch}")
    betas = (1 - batch * (1 - 0.9), 1 - batch * (1 - 0.999))
    if betas[0] <= 1e-6:
        raise ValueError(f"a batch of {batch} photos a step (TrainConfig.batch_size) makes Adam's beta1 "
                         f"1 - {batch} x 0.1 <= 0 under the batch scaling rule; use at most 9")
    return math.sqrt(batch), 1 / math.sqrt(batch), betas


def make_optimizers(params: dict[str, nn.Parameter], lrs: dict[str, float], batch: int = 1) -> dict[str, torch.optim.Adam]:
    """One Adam per parameter (the strategy ops look parameters up by identity), learning
    rate ``lrs[name]`` (already scaled for the batch), eps and betas for ``batch`` photos a
    step (:func:`batch_adam`). torch's fused Adam, on CUDA and on the CPU: the same update as its
    default one up to rounding, in one kernel per parameter and step instead of about ten (on
    CUDA a training step is short enough to feel those launches; on the CPU the fused step is
    about 4x faster)."""
    _, eps_factor, betas = batch_adam(batch)
    return {name: torch.optim.Adam([p], lr=lrs[name], eps=ADAM_EPS * eps_factor, betas=betas, fused=True)
            for name, p in params.items()}


def exponential_lr(start: float, end: float, step: int, steps: int) -> float:
    """Log-linear interpolation from ``start`` at step 0 to ``end`` at ``steps`` (3DGS's
    ``get_expon_lr_func`` without its warm-up delay)."""
    t = min(max(step / max(steps, 1), 0.0), 1.0)
    if start <= 0 or end <= 0:
        return start * (1 - t) + end * t
    return math.exp(math.log(start) * (1 - t) + math.log(end) * t)


#: the Adam settings :func:`step_adams` steps itself (torch's fused kernel, plain Adam); a group
#: with any other value goes through ``Adam.step``
_PLAIN = {"fused": True, "amsgrad": False, "maximize": False, "capturable": False, "differentiable": False,
          "decoupled_weight_decay": False}


def step_adams(optimizers) -> None:
    """``opt.step()`` for each of ``optimizers`` (``torch.optim.Adam``): for the fused, plain
    ones (:data:`_PLAIN`; those of :func:`make_optimizers` and the trainer's) one
    ``torch._foreach_add_`` of every step count and one ``torch._fused_adam_`` a parameter group,
    the calls ``Adam.step`` makes, so the same values bit for bit (tests/test_gaussians_adam.py);
    the others by their own ``step``. It skips what ``Adam.step`` does around those calls (hooks,
    profiler ranges, grouping by device and dtype), about 30 us an optimizer on the CPU VM (6
    Adam.step 202 us, this 33-39 us), and a training step makes 6 to 9 of them: the baseline's
    step 7-8 % shorter, the method's 4-5 % (in-process A/B, H100, 2026-12-25; docs/benchmarks.md).
    No step hooks run.
    The state is Adam's own (lazily made as Adam makes it), so its state_dict and the strategy's
    edits of it stay as they are."""
    calls, counts = [], []
    for opt in optimizers:
        if any(group.get(k, v) != v for group in opt.param_groups for k, v in _PLAIN.items()):
            opt.step()
            continue
        for group in opt.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            states = [_adam_state(opt.state[p], p) for p in params]
            counts += [s["step"] for s in states]
            calls.append((group, params, states))
    with torch.no_grad():  # as Adam.step
        if counts:
            torch._foreach_add_(counts, 1)
        for group, params, states in calls:
            beta1, beta2 = group["betas"]
            torch._fused_adam_(params, [p.grad for p in params], [s["exp_avg"] for s in states],
                               [s["exp_avg_sq"] for s in states], [], [s["step"] for s in states], amsgrad=False,
                               lr=group["lr"], beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"],
                               eps=group["eps"], maximize=False)


def _adam_state(state: dict, p: torch.Tensor) -> dict:
    """Fused Adam's state of ``p`` (``state``, filled as Adam fills it on first use: a float32
    step count on ``p``'s device and two zero moments)."""
    if not state:
        state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
        state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    return state
