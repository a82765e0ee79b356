"""Image composition with the sky (or a learned background colour), and the world-space ray
directions that look the sky up."""

from __future__ import annotations

import functools

import torch
from torch import nn

from warpsky.ops.rays import pixel_rays


def compose_sky(rgb: torch.Tensor, alpha: torch.Tensor, sky: torch.Tensor) -> torch.Tensor:
    """rgb + (1 - alpha) * sky: premultiplied Gaussian colour [..., H, W, 3] (the rasteriser's
    ``rgb`` with no background), accumulated opacity O [..., H, W, 1] and the sky colour along
    each pixel's ray [..., H, W, 3] -> image [..., H, W, 3]."""
    if sky.shape != rgb.shape or rgb.shape[-1] != 3:
        raise ValueError(f"rgb and sky must both be [..., H, W, 3], got {tuple(rgb.shape)} and {tuple(sky.shape)}")
    if alpha.shape != rgb.shape[:-1] + (1,):
        raise ValueError(f"alpha must be {tuple(rgb.shape[:-1]) + (1,)}, got {tuple(alpha.shape)}")
    return rgb + (1.0 - alpha) * sky


class LearnedBackground(nn.Module):
    """The colour behind the Gaussians when there is no sky module, learned with them.

    b = colour + W l_b [B, 3] (the photos' values, about [0, 1]; not clamped, so no gradient is
    ever cut): ``colour`` [3] starts at mid grey 0.5; with ``embedding_dim`` > 0 a linear head W
    [3, embedding_dim] of the building embedding l_b [B, embedding_dim] lets the background follow a
    photo's appearance (exposure, white balance). W starts at zero, so every photo starts with
    the same colour. ``embedding_dim`` = 0 (no encoders): b = colour for every photo.
    """

    def __init__(self, embedding_dim: int = 0):
        super().__init__()
        self.color = nn.Parameter(torch.full((3,), 0.5))
        self.head = nn.Linear(embedding_dim, 3, bias=False) if embedding_dim else None
        if self.head is not None:
            nn.init.zeros_(self.head.weight)

    def forward(self, l_b: torch.Tensor | None, batch: int = 1) -> torch.Tensor:
        """Background colour [B, 3] of B photos: from l_b [B, E] with the head, else ``colour``
        repeated ``batch`` times (l_b must then be None)."""
        if self.head is None:
            if l_b is not None:
                raise ValueError("this background has no embedding head: l_b must be None")
            return self.color.expand(batch, 3)
        if l_b is None or l_b.ndim != 2 or l_b.shape[1] != self.head.in_features:
            got = None if l_b is None else tuple(l_b.shape)
            raise ValueError(f"l_b must be [B, {self.head.in_features}], got {got}")
        return self.color + self.head(l_b)


def pixel_ray_directions(
    viewmat: torch.Tensor,
    K: torch.Tensor,
    width: int,
    height: int,
    jitter: bool = False,
    generator: torch.Generator | None = None,
    unit: bool = True,
) -> torch.Tensor:
    """Unit world-space ray directions [height, width, 3] through every pixel (with ``unit``
    off, the same directions unnormalised, 3 ops fewer: for readers of the direction alone,
    such as :func:`~warpsky.ops.cubemap.cubemap_lookup`, which takes any non-zero length).

    ``viewmat`` [4, 4] is world-to-camera (OpenCV camera axes: x right, y down, z forward) and
    ``K`` [3, 3] the pinhole intrinsics, in pixels (upper triangular: focal lengths, skew and
    principal point; the entries below the diagonal are not read). Pixel (row y, column x) is sampled at
    (x + 0.5, y + 0.5), or, with ``jitter``, at (x + U, y + U) with U uniform in [0, 1) drawn from
    ``generator`` (which must live on ``viewmat``'s device). Directions are in the device and
    dtype of ``viewmat``.

    float32 with no gradient asked of the camera (training's sky rays, renders): one Warp launch
    (:func:`warpsky.ops.rays.pixel_rays`) after the jitter's draws, the same rays to float32
    rounding; else (float64, or ``viewmat`` or ``K`` in an autograd graph, as under pose
    refinement) the torch formula below, differentiable.
    """
    if viewmat.shape != (4, 4):
        raise ValueError(f"viewmat must be [4, 4], got {tuple(viewmat.shape)}")
    if K.shape != (3, 3):
        raise ValueError(f"K must be [3, 3], got {tuple(K.shape)}")
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f"width and height must be >= 1, got {width} x {height}")
    dev, dt, w, h = viewmat.device, viewmat.dtype, int(width), int(height)
    offset = torch.rand(h * w, 2, generator=generator, device=dev, dtype=dt) if jitter else None
    tracked = torch.is_grad_enabled() and (viewmat.requires_grad or K.requires_grad)
    if dt == torch.float32 and K.dtype == torch.float32 and K.device == dev and not tracked:
        return pixel_rays(viewmat, K, w, h, offset, unit)
    # row vectors: d_world = R^T K^-1 [u, v, 1] is [u, v, 1] @ (K^-T R), and K^-T R solves the
    # lower-triangular K^T X = R: one small solve, which (unlike torch.linalg.inv) never waits
    # for a CUDA device to check its result
    to_world = torch.linalg.solve_triangular(K.to(dt).T, viewmat[:3, :3], upper=False)
    if jitter:  # [x + U, y + U, 1] @ to_world as [x, y, 1] @ to_world + [U, U] @ to_world[:2]: 2 ops, not 3
        corners = _pixel_points(w, h, dev, dt, 0.0).view(h * w, 3)
        rays = torch.addmm(corners @ to_world, offset, to_world[:2]).view(h, w, 3)
    else:
        rays = _pixel_points(w, h, dev, dt, 0.5) @ to_world
    return torch.nn.functional.normalize(rays, dim=-1) if unit else rays


@functools.lru_cache(maxsize=32)
def _pixel_points(width: int, height: int, device: torch.device, dtype: torch.dtype, at: float) -> torch.Tensor:
    """[height, width, 3]: (x + at, y + at, 1) for every pixel (column x, row y), in pixels; ``at``
    0 is the top-left corner, 0.5 the centre. Cached per size: made on the device once (no
    host-to-device copy a call), and never written (callers only read it into new tensors)."""
    ys, xs = torch.meshgrid(torch.arange(height, device=device, dtype=dtype) + at,
                            torch.arange(width, device=device, dtype=dtype) + at, indexing="ij")
    return torch.stack([xs, ys, torch.ones_like(xs)], dim=-1)
