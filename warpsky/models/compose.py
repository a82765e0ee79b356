"""Image composition with the sky, and the world-space ray directions that look the sky up."""

from __future__ import annotations

import torch


def compose_sky(rgb: torch.Tensor, alpha: torch.Tensor, sky: torch.Tensor) -> torch.Tensor:
    """rgb + (1 - alpha) * sky: premultiplied Gaussian colour [..., H, W, 3] (the rasteriser's
    ``rgb`` with no background), accumulated opacity O [..., H, W, 1] and the sky colour along
    each pixel's ray [..., H, W, 3] -> image [..., H, W, 3]."""
    if sky.shape != rgb.shape or rgb.shape[-1] != 3:
        raise ValueError(f"rgb and sky must both be [..., H, W, 3], got {tuple(rgb.shape)} and {tuple(sky.shape)}")
    if alpha.shape != rgb.shape[:-1] + (1,):
        raise ValueError(f"alpha must be {tuple(rgb.shape[:-1]) + (1,)}, got {tuple(alpha.shape)}")
    return rgb + (1.0 - alpha) * sky


def pixel_ray_directions(
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    jitter: bool = False,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Unit world-space ray directions [height, width, 3] through every pixel.

    ``viewmat`` [4, 4] is world-to-camera (OpenCV camera axes: x right, y down, z forward) and
    ``K`` [3, 3] the pinhole intrinsics, in pixels. Pixel (row y, column x) is sampled at
    (x + 0.5, y + 0.5), or, with ``jitter``, at (x + U, y + U) with U uniform in [0, 1) drawn from
    ``generator`` (which must live on ``viewmat``'s device). Directions are in the device and
    dtype of ``viewmat``.
    """
    if viewmat.shape != (4, 4):
        raise ValueError(f"viewmat must be [4, 4], got {tuple(viewmat.shape)}")
    if K.shape != (3, 3):
        raise ValueError(f"K must be [3, 3], got {tuple(K.shape)}")
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f"width and height must be >= 1, got {width} x {height}")
    dev, dt = viewmat.device, viewmat.dtype
    ys, xs = torch.meshgrid(torch.arange(height, device=dev, dtype=dt), torch.arange(width, device=dev, dtype=dt), indexing="ij")
    if jitter:
        offset = torch.rand(height, width, 2, generator=generator, device=dev, dtype=dt)
    else:
        offset = torch.full((height, width, 2), 0.5, device=dev, dtype=dt)
    pixels = torch.stack([xs + offset[..., 0], ys + offset[..., 1], torch.ones_like(xs)], dim=-1)
    cam = pixels @ torch.linalg.inv(K.to(dt)).T  # K^-1 [u, v, 1]
    world = cam @ viewmat[:3, :3]  # R^T d for each d
    return torch.nn.functional.normalize(world, dim=-1)
