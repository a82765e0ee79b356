"""The sky-aware method's per-pixel loss terms (masked L1, both halves of the opacity loss) and
the masked image the D-SSIM reads, as one Warp kernel forward and one backward
(``warpsky.kernels.pixel_losses``) instead of about 35 small torch ops forward and 20 backward
(each a CUDA launch), in a training step bound by launches.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
import warp as wp

from warpsky.kernels.pixel_losses import pixel_losses_backward, pixel_losses_forward

from .interop import on_stream, to_warp, warp_device

#: pixels each CUDA thread of the forward sums (torch adds the threads' partial sums). Warp runs
#: a CPU launch's threads one after another, so there one thread takes every pixel in order.
PIXELS_PER_THREAD = 16
#: floor of the masked means' denominators (an empty mask gives a mean of 0)
MIN_WEIGHT = 1e-12


class PixelLosses(NamedTuple):
    """What :func:`pixel_losses` gives: ``filled`` [..., H, W, 3] (pred where kept, the target
    elsewhere), ``keep`` [..., H, W, 1] float32 (the photometric terms' mask), the masked means
    ``l1``, ``sky_opacity`` and ``static_opacity`` [] float32 (0 for a term switched off or an
    empty mask; each its own tensor, so that each term's gradient reaches the backward kernel
    with no op between) and ``keep_weight`` [] float32: 3 sum(keep), floored at ``MIN_WEIGHT``
    (the D-SSIM's denominator)."""

    filled: torch.Tensor
    keep: torch.Tensor
    l1: torch.Tensor
    sky_opacity: torch.Tensor
    static_opacity: torch.Tensor
    keep_weight: torch.Tensor


class _PixelLosses(torch.autograd.Function):
    @staticmethod
    def forward(ctx, pred, target, alpha, transient, sky, eps, mask_transient, sky_terms, static_term):
        dev, n = pred.device, pred.shape[0]
        filled, keep = torch.empty_like(pred), torch.empty(n, device=dev)
        threads = 1 if dev.type == "cpu" else max(1, -(-n // PIXELS_PER_THREAD))
        partials = torch.empty(threads, 6, dtype=torch.float64, device=dev)
        flags = [eps, int(mask_transient), int(sky_terms), int(static_term)]
        with on_stream(dev):
            wp.launch(pixel_losses_forward, dim=threads,
                      inputs=[to_warp(pred, wp.vec3), to_warp(target, wp.vec3), to_warp(alpha), to_warp(transient),
                              to_warp(sky), *flags, to_warp(filled, wp.vec3), to_warp(keep), to_warp(partials)],
                      device=warp_device(dev))
        sums = partials.sum(0).float()  # the float64 sums of the threads, rounded once
        weights = sums[3:].clamp_min(MIN_WEIGHT)
        means = sums[:3] / weights
        keep_weight = weights[0]
        ctx.mark_non_differentiable(keep, keep_weight)
        ctx.set_materialize_grads(False)
        ctx.save_for_backward(pred, target, alpha, transient, sky, weights)
        ctx.flags = flags
        return filled, keep, keep_weight, means[0], means[1], means[2]

    @staticmethod
    def backward(ctx, v_filled, _v_keep, _v_keep_weight, *v_means):
        """One launch: the cotangent of each mean over its weight, read on the device."""
        pred, target, alpha, transient, sky, weights = ctx.saved_tensors
        dev = pred.device
        v_filled = v_filled if v_filled is not None else torch.zeros_like(pred)
        v_means = [v if v is not None else _zero(dev) for v in v_means]
        v_pred, v_alpha = torch.empty_like(pred), torch.empty_like(alpha)
        with on_stream(dev):
            wp.launch(pixel_losses_backward, dim=pred.shape[0],
                      inputs=[to_warp(pred, wp.vec3), to_warp(target, wp.vec3), to_warp(alpha), to_warp(transient),
                              to_warp(sky), *ctx.flags, to_warp(v_filled, wp.vec3), *map(to_warp, v_means),
                              to_warp(weights), to_warp(v_pred, wp.vec3), to_warp(v_alpha)],
                      device=warp_device(dev))
        return v_pred, None, v_alpha if ctx.needs_input_grad[2] else None, None, None, None, None, None, None


@functools.lru_cache(maxsize=8)
def _zero(device: torch.device) -> torch.Tensor:
    """A float32 0 [] on ``device``, made once: the cotangent of a mean that is in no loss (the
    backward kernel only reads it), instead of a fill a step."""
    return torch.zeros((), device=device)


def _flat_mask(mask: torch.Tensor, image: torch.Tensor, name: str) -> torch.Tensor:
    """``mask`` [..., H, W] or [..., H, W, 1] (bool or float) of ``image`` [..., H, W, C] as
    float32 [N] (N = ... H W); ValueError on another shape."""
    if mask.shape != image.shape[:-1] and mask.shape != image.shape[:-1] + (1,):
        raise ValueError(f"{name} must be {tuple(image.shape[:-1])} or with a trailing 1, got {tuple(mask.shape)}")
    return mask.detach().to(torch.float32).reshape(-1)


def pixel_losses(pred: torch.Tensor, target: torch.Tensor, transient: torch.Tensor | None,
                 alpha: torch.Tensor | None = None, sky: torch.Tensor | None = None, *, mask_transient: bool = True,
                 static_term: bool = True, eps: float = 1e-6) -> PixelLosses:
    """The per-pixel terms of one composed image ``pred`` [..., H, W, 3] (float32, linear RGB,
    differentiable) against the photo ``target`` (same shape; no gradient), in one pass.

    ``transient`` [..., H, W] or [..., H, W, 1] (bool, or float weights in [0, 1]) marks the pixels
    that are neither sky nor static scene; keep = 1 - transient, or 1 with ``mask_transient``
    off (then every pixel supervises the photometric terms). ``alpha`` O [..., H, W, 1] (float32,
    differentiable) and the ``sky`` mask (as ``transient``) give the opacity terms; both None:
    none (both opacity means are 0). The masks get no gradient. The means (module
    ``warpsky.kernels.pixel_losses``, every mean's denominator floored at ``MIN_WEIGHT``, so 0
    for an empty mask):

    - ``l1``, the masked L1: sum keep |pred - target| / (3 sum keep), over the channels too;
    - ``sky_opacity``: sum s (-log((1 - O) + eps O)) / sum s, the cross-entropy of O against
      "transparent" on the sky: 0 at O = 0, -log(eps) at O = 1, its gradient at most
      (1 - eps) / eps;
    - ``static_opacity`` (``static_term``; else 0): sum st (-log(eps + (1 - eps) O)) / sum st over
      st = (1 - transient) (1 - s), the static scene: the cross-entropy against "opaque", 0 at
      O = 1 and -log(eps) at O = 0 (not in the paper: ``LossConfig.opaque_static`` says why).

    ``transient`` may be None only where nothing reads it: ``mask_transient`` off and no static
    term (``static_term`` off or no opacity terms). No host sync. ValueError on other shapes or
    dtypes.
    """
    if pred.shape != target.shape or pred.ndim < 3 or pred.shape[-1] != 3:
        raise ValueError(f"pred and target must both be [..., H, W, 3], got {tuple(pred.shape)} and "
                         f"{tuple(target.shape)}")
    if pred.dtype != torch.float32 or target.dtype != torch.float32 or pred.device != target.device:
        raise ValueError(f"pred and target must be float32 on one device, got {pred.dtype} on {pred.device} and "
                         f"{target.dtype} on {target.device}")
    sky_terms = alpha is not None
    if sky_terms != (sky is not None):
        raise ValueError("alpha and sky come together (the opacity terms) or not at all")
    static_term = static_term and sky_terms
    if transient is None and (mask_transient or static_term):
        raise ValueError("transient is needed by the photometric mask (mask_transient) and the static opacity term")
    if sky_terms and (alpha.shape != pred.shape[:-1] + (1,) or alpha.dtype != torch.float32):
        raise ValueError(f"alpha must be float32 {tuple(pred.shape[:-1]) + (1,)}, got {alpha.dtype} "
                         f"{tuple(alpha.shape)}")
    none = pred.new_empty(0)
    filled, keep, keep_weight, *means = _PixelLosses.apply(
        pred.reshape(-1, 3), target.detach().reshape(-1, 3), alpha.reshape(-1) if sky_terms else none,
        _flat_mask(transient, pred, "transient") if transient is not None else none,
        _flat_mask(sky, pred, "sky") if sky_terms else none, float(eps), mask_transient, sky_terms, static_term)
    return PixelLosses(filled.reshape(pred.shape), keep.reshape(pred.shape[:-1] + (1,)), *means, keep_weight)
