"""``DefaultStrategy``: 3DGS adaptive density control (clone, split, prune, opacity reset),
kept out of the training loop as a gsplat-style Strategy.

The trainer calls, per step::

    for each of the step's B cameras:
        rgb, alpha, info = warpsky.rasterize(..., absgrad=strategy.absgrad)
        info.update(width=W, height=H, n_cameras=B)   # meta itself, not a copy: backward writes means2d_absgrad into it
        strategy.step_pre_backward(params, optimizers, state, step, info)
        (loss / B).backward()
    for opt in optimizers.values(): opt.step(); opt.zero_grad(set_to_none=True)
    strategy.step_post_backward(params, optimizers, state, step, infos)   # the B infos; may replace params

(after the optimizer step, as gsplat does: a refine replaces the parameters, and Adam skips new
ones that have no gradient yet, so stepping after it would lose that step's update.)

``params``/``optimizers`` follow :mod:`warpsky.strategy.ops` (log-scales, opacity logits, one
Adam per parameter). ``state`` is a plain dict made by :meth:`DefaultStrategy.initialize_state`;
``torch.save(state)`` / ``torch.load`` restores it exactly. Besides the strategy's own entries, the
caller may register further per-Gaussian tensors in it (leading size N, e.g. how often each
Gaussian was seen in sky pixels): every refine keeps them row-consistent (copied for clones and
split children, dropped on removal) so that ``prune_hook`` can read them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import torch

from .ops import Optimizers, Params, grow, num_gaussians, remove, reset_opacity
from .settings import DensityControl

PruneHook = Callable[[Params, dict, int], torch.Tensor]


@dataclass
class DefaultStrategy(DensityControl):
    """3DGS densification with gsplat's defaults: the settings of :class:`DensityControl`
    (when to grow, prune and reset; lengths in units of ``scene_scale``) and

    Attributes:
        scene_scale: scene extent [world units]; 3DGS uses 1.1 x the largest distance of a camera
            centre from the mean camera centre. Scales the two 3D size thresholds.
        prune_hook: optional ``f(params, state, step) -> bool [N]``, called at each refine after
            growth (N is then the grown count); True rows are removed along with the low-opacity
            and too-large ones. For the sky loss to remove Gaussians that sit in the sky.
    """

    scene_scale: float = 1.0
    prune_hook: PruneHook | None = None

    def initialize_state(self, params: Params) -> dict:
        """A fresh state for the N Gaussians of ``params``: ``grad2d`` [N] float32 (sum over
        visible steps of the NDC gradient norm), ``count`` [N] float32 (visible steps) and
        ``step`` (the last step seen by step_post_backward, -1 before the first)."""
        for key in ("means", "quats", "scales", "opacities"):
            if key not in params:
                raise KeyError(f"DefaultStrategy needs params[{key!r}]")
        n, device = num_gaussians(params), params["means"].device
        return {"grad2d": torch.zeros(n, device=device), "count": torch.zeros(n, device=device), "step": -1}

    def collects(self, step: int) -> bool:
        """Whether step ``step`` gathers the screen-space gradient statistics: only steps before
        ``refine_stop``, as no refine reads them after it."""
        return step < self.refine_stop

    def step_pre_backward(self, params: Params, optimizers: Optimizers, state: dict, step: int,
                          info: dict) -> None:
        """Keep the screen-space gradient of ``info["means2d"]`` [N,2] after backward, on the
        steps that collect it (:meth:`collects`; a copy of it in each backward otherwise)."""
        if self.collects(step):
            info["means2d"].retain_grad()

    def step_post_backward(self, params: Params, optimizers: Optimizers, state: dict, step: int,
                           info: dict | list[dict], generator: torch.Generator | None = None,
                           all_reduce: Callable[[torch.Tensor], None] | None = None) -> dict[str, int]:
        """Accumulate the gradient statistics of this step; refine and reset when due.

        ``info`` is rasterize's ``meta`` dict of one camera, or a list of them (the step's
        batch), each the same object rasterize returned, updated with ``width`` and ``height``
        [px] and, when the loss is the mean over a batch of B cameras, ``n_cameras`` = B:
        ``means2d`` [N,2] (its grad after backward), ``radii`` [N] (0 = not visible),
        ``means2d_absgrad`` [N,2] in absgrad mode. Each camera counts as one visible step of the
        Gaussians it sees, its gradient times ``n_cameras`` (undoing the batch mean, as gsplat
        does), so the thresholds keep their per-camera meaning at any batch size.
        ``all_reduce`` (``f(tensor)``, summing it in place over the processes of a distributed
        run) makes this step's statistics those of the whole batch on every process, so every
        process refines alike. ``generator`` seeds the split samples. Returns the numbers of
        Gaussians ``duplicated``, ``split`` and ``pruned`` by this step (zeros when no refine ran).
        """
        state["step"] = step
        counts = {"duplicated": 0, "split": 0, "pruned": 0}
        if not self.collects(step):
            return counts
        self._accumulate(state, [info] if isinstance(info, dict) else info, all_reduce)
        if step > self.refine_start and step % self.refine_every == 0:
            counts = self._refine(params, optimizers, state, step, generator)
        if step > 0 and step % self.reset_every == 0:
            reset_opacity(params, optimizers, self.reset_value)
        return counts

    def _accumulate(self, state: dict, infos: list[dict],
                    all_reduce: Callable[[torch.Tensor], None] | None) -> None:
        """Add this step's statistics to ``state``: per Gaussian [N], the sums over the step's
        cameras of :meth:`_camera_statistics` (summed over the processes by ``all_reduce``)."""
        grad2d = count = None
        for info in infos:
            norm, seen = self._camera_statistics(info)
            grad2d, count = (norm, seen) if grad2d is None else (grad2d + norm, count + seen)
        if all_reduce is not None:
            both = torch.stack([grad2d, count])
            all_reduce(both)
            grad2d, count = both
        state["grad2d"] += grad2d
        state["count"] += count

    def _camera_statistics(self, info: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """One camera's (gradient norm, visible) [N] float32: the norm of the screen-space
        gradient in NDC units, times ``n_cameras`` (see :meth:`step_post_backward`), where the
        Gaussian is visible (radius > 0), else 0; and 1 where visible, else 0."""
        if self.absgrad and "means2d_absgrad" not in info:
            raise KeyError("absgrad mode needs rasterize(..., absgrad=True) and its meta dict itself as info "
                           "(backward writes means2d_absgrad into it)")
        grad = info["means2d_absgrad"] if self.absgrad else info["means2d"].grad
        if grad is None:
            raise RuntimeError("no screen-space gradient: call step_pre_backward before backward()")
        scale = _ndc_scale(info["width"], info["height"], info.get("n_cameras", 1), grad.device, grad.dtype)
        visible = info["radii"] > 0
        return torch.where(visible, (grad.detach() * scale).norm(dim=-1), 0.0), visible.to(grad.dtype)

    def _refine(self, params: Params, optimizers: Optimizers, state: dict, step: int,
                generator: torch.Generator | None) -> dict[str, int]:
        n = num_gaussians(params)
        mean_grad = state["grad2d"] / state["count"].clamp_min(1.0)
        high = mean_grad > self.grow_grad2d
        small = params["scales"].detach().exp().amax(dim=-1) <= self.grow_scale3d * self.scene_scale
        clone, spread = self._within_cap(high & small, high & ~small, mean_grad, n)
        n_clone, n_split = grow(params, optimizers, clone, spread, 2, state, generator)

        prune = torch.sigmoid(params["opacities"].detach()) < self.prune_opa
        if step > self.reset_every:
            prune |= params["scales"].detach().exp().amax(dim=-1) > self.prune_scale3d * self.scene_scale
        if self.prune_hook is not None:
            prune |= self.prune_hook(params, state, step)
        n_prune = int(prune.sum())
        remove(params, optimizers, prune, state)
        state["grad2d"].zero_()
        state["count"].zero_()
        return {"duplicated": n_clone, "split": n_split, "pruned": n_prune}

    def _within_cap(self, clone: torch.Tensor, spread: torch.Tensor, mean_grad: torch.Tensor,
                    n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The clone and split masks [N] limited to the ``cap_max - n`` candidates of highest
        mean gradient (each adds one Gaussian)."""
        grow = clone | spread
        budget = max(self.cap_max - n, 0)
        if int(grow.sum()) <= budget:
            return clone, spread
        ranked = torch.where(grow, mean_grad, -torch.inf).argsort(descending=True, stable=True)
        keep = torch.zeros_like(grow)
        keep[ranked[:budget]] = True
        return clone & keep, spread & keep


@functools.lru_cache(maxsize=32)
def _ndc_scale(width: int, height: int, cameras: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """[2] = (width / 2, height / 2) x cameras: pixel gradients to NDC units, undoing a batch
    mean over ``cameras``. Made once per image size: no host-to-device copy a camera a step
    (on CUDA a blocking copy, which waits for the work queued before it)."""
    return torch.tensor([width / 2.0 * cameras, height / 2.0 * cameras], device=device, dtype=dtype)
