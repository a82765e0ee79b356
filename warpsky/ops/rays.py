"""Pixel ray directions in one Warp launch (``warpsky.kernels.camera.pixel_rays_kernel``), for
:func:`warpsky.models.pixel_ray_directions` where no gradient is asked of the camera.

The torch formula there takes about six ops, a triangular solve among them: 0.59 ms of host time
a call on an H200's host, where a Warp launch with two array views costs about 34 us (an H100's
host); a method step draws its sky rays once (the sky colour match and the render share them),
renders and evaluations once a view. In-process A/B on an H100, 2026-12-25, when a method step
drew them twice: the method's step 7-8 % shorter (docs/benchmarks.md, seventh round)."""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.camera import pixel_rays_kernel

from .interop import on_stream, to_warp, warp_device


def pixel_rays(viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int,
               offsets: torch.Tensor | None = None, unit: bool = True) -> torch.Tensor:
    """World ray directions [height, width, 3] float32 (not differentiable) of the camera
    ``viewmat`` [4, 4] (world-to-camera) with intrinsics ``K`` [3, 3] (upper triangular, in
    pixels), both float32 on one device: through each pixel's centre, or through (x, y) +
    ``offsets`` [height * width, 2] (row-major pixels, in pixels); unit length where ``unit``.
    The arguments are :func:`warpsky.models.pixel_ray_directions`'s, checked there."""
    dev, w, h = viewmat.device, int(width), int(height)
    rays = torch.empty(h * w, 3, device=dev)
    jittered = offsets is not None
    with on_stream(dev):  # no offsets: a null array, which the kernel does not read
        wp.launch(pixel_rays_kernel, dim=h * w,
                  inputs=[to_warp(viewmat, wp.mat44), to_warp(K, wp.mat33),
                          to_warp(offsets, wp.vec2) if jittered else None, int(jittered), w, int(unit)],
                  outputs=[to_warp(rays, wp.vec3)], device=warp_device(dev))
    return rays.view(h, w, 3)
