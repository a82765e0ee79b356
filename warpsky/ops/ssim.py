"""SSIM map of two images, differentiable w.r.t. the first (the training loss's D-SSIM term),
as two Warp kernels (``warpsky.kernels.ssim``) instead of a dozen convolutions and their
backward: the same map as kornia's ``metrics.ssim`` (Gaussian window, sigma 1.5, reflect
padding, data range 1, eps 0), in the rasteriser's [H, W, C] layout.
"""

from __future__ import annotations

import functools
import math

import torch
import warp as wp

from warpsky.kernels.ssim import ssim_backward, ssim_forward

from .interop import on_stream, to_warp, warp_device

#: SSIM's constants for data range 1: (0.01 L)^2 and (0.03 L)^2.
C1, C2 = 0.01**2, 0.03**2
#: standard deviation of the Gaussian window [px] (the SSIM paper's, kornia's and 3DGS's).
SIGMA = 1.5


@functools.lru_cache(maxsize=8)
def gaussian_window(window: int, device: torch.device) -> torch.Tensor:
    """The 1-D window [window] float32 on ``device``: exp(-t^2 / (2 SIGMA^2)) at the integer taps
    t = -(window // 2) .. window // 2, normalised to sum 1."""
    r = window // 2
    taps = [math.exp(-(t * t) / (2.0 * SIGMA * SIGMA)) for t in range(-r, r + 1)]
    total = sum(taps)
    return torch.tensor([t / total for t in taps], dtype=torch.float32, device=device)


class _SsimMap(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, y, window):
        dev = x.device
        g = gaussian_window(window, dev)
        out = torch.empty_like(x)
        grad = x.requires_grad
        partials = [torch.empty_like(x) if grad else torch.empty(0, 0, 0, device=dev) for _ in range(3)]
        args = [to_warp(x), to_warp(y), to_warp(g), window // 2, C1, C2, int(grad)]
        with on_stream(dev):
            wp.launch(ssim_forward, dim=tuple(x.shape), inputs=[*args, to_warp(out), *map(to_warp, partials)],
                      device=warp_device(dev))
        ctx.save_for_backward(x, y, *partials)
        ctx.window = window
        return out

    @staticmethod
    def backward(ctx, v_ssim):
        x, y, *partials = ctx.saved_tensors
        dev = x.device
        v_x = torch.empty_like(x)
        with on_stream(dev):
            wp.launch(ssim_backward, dim=tuple(x.shape),
                      inputs=[to_warp(x), to_warp(y), to_warp(gaussian_window(ctx.window, dev)), ctx.window // 2,
                              to_warp(v_ssim.float()), *map(to_warp, partials), to_warp(v_x)],
                      device=warp_device(dev))
        return v_x, None, None


def ssim_map(x: torch.Tensor, y: torch.Tensor, window: int = 11) -> torch.Tensor:
    """Per-pixel SSIM [..., H, W, C] of images ``x`` and ``y`` [..., H, W, C] (float32, one
    device): Gaussian window of ``window`` taps (odd; sigma 1.5), reflect padding, data range 1,
    no eps. Differentiable w.r.t. ``x`` only (``y`` is the photo). ValueError on other shapes,
    dtypes or an even window."""
    if x.shape != y.shape or x.ndim < 3:
        raise ValueError(f"ssim_map: x and y must both be [..., H, W, C], got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.dtype != torch.float32 or y.dtype != torch.float32 or x.device != y.device:
        raise ValueError(f"ssim_map: x and y must be float32 on one device, got {x.dtype} on {x.device} and "
                         f"{y.dtype} on {y.device}")
    if window < 1 or window % 2 == 0:
        raise ValueError(f"ssim_map: the window must be odd and positive, got {window}")
    if x.ndim == 3:  # one image (the training loss's): no slice, whose backward costs launches
        return _SsimMap.apply(x.contiguous(), y.detach().contiguous(), window)
    h, w, c = x.shape[-3:]
    flat_x, flat_y = x.reshape(-1, h, w, c), y.reshape(-1, h, w, c)
    maps = [_SsimMap.apply(flat_x[b].contiguous(), flat_y[b].detach().contiguous(), window)
            for b in range(flat_x.shape[0])]
    return torch.stack(maps).reshape(x.shape) if len(maps) > 1 else maps[0].reshape(x.shape)
