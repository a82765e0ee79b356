"""The sky colour match's gain and level error of each image from its sky sums: one Warp launch
forward and one backward (``warpsky.kernels.sky_match``) where torch dispatched about 16 small
ops forward and 16 backward on [B, 2, 3] tensors, in a training step bound by launches; and
their pure-torch twin (any dtype, the reference of the tests).

What the terms mean and why: :func:`warpsky.models.sky_gain` and
:func:`warpsky.models.sky_level_error`.
"""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.sky_match import match_backward, match_forward

from .interop import on_stream, to_warp, warp_device

#: sky pixels at which the matched gain counts half (fewer: it shrinks towards 1)...
GAIN_HALF_PIXELS = 64.0
#: ...and the range it is clamped to.
GAIN_RANGE = (0.125, 8.0)
#: mean sky colour below which the level error's log turns linear.
LEVEL_FLOOR = 1e-4


class _MatchTerms(torch.autograd.Function):
    @staticmethod
    def forward(ctx, sums, n):
        dev, b = sums.device, sums.shape[0]
        gain, level = torch.empty(b, 3, device=dev), torch.empty(b, device=dev)
        with on_stream(dev):
            wp.launch(match_forward, dim=b, inputs=[to_warp(sums), to_warp(n), GAIN_HALF_PIXELS, *GAIN_RANGE,
                                                    LEVEL_FLOOR, to_warp(gain), to_warp(level)],
                      device=warp_device(dev))
        ctx.mark_non_differentiable(gain)
        ctx.set_materialize_grads(False)  # no zeros made for the gain's cotangent, which is never read
        ctx.save_for_backward(sums, n)
        return gain, level

    @staticmethod
    def backward(ctx, _v_gain, v_level):
        if v_level is None:
            return None, None
        sums, n = ctx.saved_tensors
        v_sums = torch.empty_like(sums)
        with on_stream(sums.device):
            wp.launch(match_backward, dim=sums.shape[0],
                      inputs=[to_warp(sums), to_warp(n), GAIN_HALF_PIXELS, LEVEL_FLOOR, to_warp(v_level),
                              to_warp(v_sums)],
                      device=warp_device(sums.device))
        return v_sums, None


def match_terms(sums: torch.Tensor, n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(gain [B, 3], no gradient; level error [B], differentiable in the sky's sums) of B images
    from ``sums`` [B, 2, 3] (each image's photo sums, then its neural sky's, over its sky pixels)
    and their pixel counts ``n`` [B, 1] (no gradient): the Warp kernels for float32, else
    :func:`match_terms_torch`. ValueError on other shapes."""
    if sums.ndim != 3 or sums.shape[1:] != (2, 3) or n.shape != (sums.shape[0], 1):
        raise ValueError(f"sums must be [B, 2, 3] and n [B, 1], got {tuple(sums.shape)} and {tuple(n.shape)}")
    if sums.dtype != torch.float32 or n.dtype != torch.float32:
        return match_terms_torch(sums, n)
    return _MatchTerms.apply(sums, n.detach().reshape(-1))


def match_terms_torch(sums: torch.Tensor, n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`match_terms` in torch ops (any dtype): the kernels' twin."""
    trust = n / (n + GAIN_HALF_PIXELS)  # [B, 1]
    photo_sum, predicted_sum = sums.detach().unbind(1)
    ratio = photo_sum / predicted_sum.clamp_min(1e-6)
    gain = torch.addcmul(1.0 - trust, trust, ratio).clamp(*GAIN_RANGE)  # 1 + trust (ratio - 1)
    photo_log, predicted_log = floored_log(sums / n.clamp_min(1.0)[..., None]).unbind(1)  # [B, 3] each
    return gain, trust[:, 0] * (photo_log - predicted_log).square().mean(dim=1)


def floored_log(x: torch.Tensor) -> torch.Tensor:
    """log x from LEVEL_FLOOR up, below it the tangent line there (finite, slope 1 / LEVEL_FLOOR):
    log max(x, LEVEL_FLOOR) - relu(LEVEL_FLOOR - x) / LEVEL_FLOOR, whose gradient is 1 / x from
    the floor up (at the floor too: the clamp passes it there, the relu does not) and
    1 / LEVEL_FLOOR below."""
    return torch.add(x.clamp_min(LEVEL_FLOOR).log(), torch.relu(LEVEL_FLOOR - x), alpha=-1.0 / LEVEL_FLOOR)
