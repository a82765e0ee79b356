"""The sum of squared differences of the TV pairs of padded cubemap faces (differentiable), and
its torch twin: the TV term of the sky-aware loss (:func:`warpsky.losses.total_variation`).

* :func:`ring_tv` runs the Warp kernels (``warpsky.kernels.tv``) on the rings' device: one
  launch and one sum forward, one launch backward, exact in float32 (a 2 x 2 convolution did
  this before; on CUDA, cuDNN ran it in TF32, which rounds each texel to 10 mantissa bits before
  the difference of two close values, and spent about 0.7 ms a method step on it and its
  layout conversions: docs/benchmarks.md, "Fifth round").
* :func:`ring_tv_torch` is the twin (any float dtype; the float64 path and the tests').
"""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.tv import ring_tv_backward, ring_tv_rows

from .interop import on_stream, to_warp, warp_device


class _RingTV(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rings: torch.Tensor) -> torch.Tensor:
        rings = rings.detach().contiguous()
        m, n = rings.shape[0], rings.shape[1]
        partial = torch.empty(m, n - 1, dtype=torch.float32, device=rings.device)
        with on_stream(rings.device):
            wp.launch(ring_tv_rows, dim=(m, n - 1), inputs=[to_warp(rings)], outputs=[to_warp(partial)],
                      device=warp_device(rings.device))
        ctx.save_for_backward(rings)
        return partial.sum()

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        (rings,) = ctx.saved_tensors
        grad = torch.empty_like(rings)
        with on_stream(rings.device):
            wp.launch(ring_tv_backward, dim=rings.shape, inputs=[to_warp(rings), to_warp(grad_out.float().reshape(1))],
                      outputs=[to_warp(grad)], device=warp_device(rings.device))
        return grad


def _check(rings: torch.Tensor) -> None:
    if rings.ndim != 3 or rings.shape[1] != rings.shape[2] or rings.shape[1] < 3:
        raise ValueError(f"rings must be [M, L+2, L+2] with L >= 1, got {tuple(rings.shape)}")


def ring_tv(rings: torch.Tensor) -> torch.Tensor:
    """Sum over the M rings [M, L+2, L+2] (float32, any device) of the squared differences of
    their TV pairs (``warpsky.kernels.tv``): [] float32, differentiable w.r.t. ``rings``. No host
    sync. ValueError for a shape that is not M padded faces."""
    _check(rings)
    if rings.dtype != torch.float32:
        raise ValueError(f"ring_tv takes float32 rings (ring_tv_torch any float dtype), got {rings.dtype}")
    return _RingTV.apply(rings)


def ring_tv_torch(rings: torch.Tensor) -> torch.Tensor:
    """:func:`ring_tv` in pure torch, in ``rings``' dtype: the differences of two slices each
    direction."""
    _check(rings)
    h = rings[:, 1:-1, 1:] - rings[:, 1:-1, :-1]
    v = rings[:, 1:, 1:-1] - rings[:, :-1, 1:-1]
    return h.square().sum() + v.square().sum()
