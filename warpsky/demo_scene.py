"""A small built-in Gaussian scene (a colonnade on a plaza under a gradient sky) for the demo
and the benchmarks: no files needed."""

from __future__ import annotations

import math

import torch


def demo_gaussians(n_per_column: int = 300, columns: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    """Gaussians of a ring of columns, a roof ring and a ground disc, centred at the origin,
    y pointing down (OpenCV-style world, ground at y = 0, columns up to y = -2).

    Returns means [N,3], quats [N,4], scales [N,3] (linear), opacities [N], colors [N,3] RGB.
    """
    g = torch.Generator().manual_seed(seed)
    parts = []
    for k in range(columns):
        a = 2 * math.pi * k / columns
        t = torch.rand(n_per_column, generator=g)
        phi = 2 * math.pi * torch.rand(n_per_column, generator=g)
        pos = torch.stack([1.5 * math.cos(a) + 0.15 * torch.cos(phi), -2.0 * t, 1.5 * math.sin(a) + 0.15 * torch.sin(phi)], -1)
        col = torch.tensor([0.85, 0.8, 0.7]) * (0.8 + 0.2 * t[:, None])
        parts.append((pos, col, 0.04))
    n_roof = columns * n_per_column // 2
    a = 2 * math.pi * torch.rand(n_roof, generator=g)
    r = 1.5 + 0.25 * (2 * torch.rand(n_roof, generator=g) - 1)
    roof = torch.stack([r * torch.cos(a), -2.0 - 0.15 * torch.rand(n_roof, generator=g), r * torch.sin(a)], -1)
    parts.append((roof, torch.tensor([0.7, 0.25, 0.2]).expand(n_roof, 3), 0.06))
    n_ground = columns * n_per_column
    rg = 3.0 * torch.sqrt(torch.rand(n_ground, generator=g))
    ag = 2 * math.pi * torch.rand(n_ground, generator=g)
    ground = torch.stack([rg * torch.cos(ag), 0.02 * torch.randn(n_ground, generator=g), rg * torch.sin(ag)], -1)
    checker = ((torch.floor(ground[:, 0] * 2) + torch.floor(ground[:, 2] * 2)) % 2)[:, None]
    parts.append((ground, torch.tensor([0.35, 0.45, 0.3]) + 0.2 * checker, 0.08))

    means = torch.cat([p[0] for p in parts])
    colors = torch.cat([p[1] for p in parts]).clamp(0, 1)
    size = torch.cat([torch.full((p[0].shape[0],), p[2]) for p in parts])
    n = means.shape[0]
    scales = size[:, None] * (0.5 + torch.rand(n, 3, generator=g))
    quats = torch.randn(n, 4, generator=g)
    opacities = 0.6 + 0.4 * torch.rand(n, generator=g)
    return dict(means=means, quats=quats, scales=scales, opacities=opacities, colors=colors)


def orbit_viewmats(n_views: int, radius: float = 5.0, height: float = -1.6, target=(0.0, -0.9, 0.0)) -> list[torch.Tensor]:
    """World-to-camera [4,4] matrices (OpenCV axes) on a circle around ``target``."""
    views = []
    tgt = torch.tensor(target, dtype=torch.float64)
    for k in range(n_views):
        a = 2 * math.pi * k / n_views
        eye = torch.tensor([radius * math.cos(a), height, radius * math.sin(a)], dtype=torch.float64)
        z = (tgt - eye) / (tgt - eye).norm()
        x = torch.linalg.cross(z, torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64))
        x = x / x.norm()
        y = torch.linalg.cross(z, x)
        vm = torch.eye(4, dtype=torch.float64)
        vm[:3, :3] = torch.stack([x, y, z])
        vm[:3, 3] = -vm[:3, :3] @ eye
        views.append(vm.float())
    return views


def sky_gradient(width: int, height: int) -> torch.Tensor:
    """A vertical blue-to-pale gradient [H,W,3], the demo's background."""
    t = torch.linspace(0, 1, height)[:, None, None]
    return (torch.tensor([0.35, 0.55, 0.9]) * (1 - t) + torch.tensor([0.85, 0.9, 0.95]) * t).expand(height, width, 3).contiguous()
