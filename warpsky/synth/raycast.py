"""Ray casting of analytic shapes in torch (independent of warpsky's Gaussian rasteriser).

Rays are origins ``o`` [N,3] and unit directions ``d`` [N,3] (float32, world units). Each shape's
``intersect(o, d)`` returns the nearest hit distance ``t`` [N] (``inf`` where missed, hits with
t <= ``T_MIN`` ignored) and the outward unit normal [N,3] there. :func:`cast` returns the nearest
hit over a list of shapes and which shape it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

#: hits closer than this (world units) are ignored, so that shadow rays leave their surface.
T_MIN = 1e-4
INF = float("inf")


@dataclass
class ConvexPolyhedron:
    """Intersection of half-spaces ``normals @ x <= offsets``; normals [P,3] (unit), offsets [P].

    Boxes, roof prisms and pyramids are all of this kind. ``material`` names its texture.
    """

    normals: torch.Tensor
    offsets: torch.Tensor
    material: str

    @classmethod
    def box(cls, lo: Sequence[float], hi: Sequence[float], material: str) -> "ConvexPolyhedron":
        """Axis-aligned box from corner ``lo`` to corner ``hi``."""
        eye = torch.eye(3)
        normals = torch.cat([eye, -eye])
        offsets = torch.tensor([hi[0], hi[1], hi[2], -lo[0], -lo[1], -lo[2]], dtype=torch.float32)
        return cls(normals, offsets, material)

    @classmethod
    def from_points(cls, normals: Sequence[Sequence[float]], points: Sequence[Sequence[float]], material: str) -> "ConvexPolyhedron":
        """Half-spaces given by an outward normal and a point on each bounding plane."""
        n = torch.nn.functional.normalize(torch.tensor(normals, dtype=torch.float32), dim=1)
        p = torch.tensor(points, dtype=torch.float32)
        return cls(n, (n * p).sum(1), material)

    def contains(self, x: torch.Tensor) -> torch.Tensor:
        """bool [N]: points x [N,3] inside (or on) the polyhedron."""
        return (x @ self.normals.T <= self.offsets + 1e-5).all(1)

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        nd = d @ self.normals.T  # [N,P]
        dist = self.offsets - o @ self.normals.T  # [N,P], >= 0 inside the half-space
        safe = torch.where(nd.abs() < 1e-12, torch.full_like(nd, 1e-12), nd)
        t = dist / safe
        entering = nd < 0
        t_in = torch.where(entering, t, torch.full_like(t, -INF))
        t_out = torch.where(nd > 0, t, torch.full_like(t, INF))
        # a ray parallel to a plane and outside it never enters
        parallel_out = (nd.abs() < 1e-12) & (dist < 0)
        t_enter, face = t_in.max(1)
        t_exit = t_out.min(1).values
        hit = (t_enter <= t_exit) & (t_enter > T_MIN) & ~parallel_out.any(1)
        t_hit = torch.where(hit, t_enter, torch.full_like(t_enter, INF))
        return t_hit, self.normals[face]


@dataclass
class VerticalCylinder:
    """Closed cylinder with a vertical (z) axis through (cx, cy), radius r, from z0 to z1."""

    cx: float
    cy: float
    r: float
    z0: float
    z1: float
    material: str

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ox, oy = o[:, 0] - self.cx, o[:, 1] - self.cy
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        c = ox**2 + oy**2 - self.r**2
        disc = b * b - 4 * a * c
        sq = torch.sqrt(disc.clamp(min=0))
        a_safe = a.clamp(min=1e-12)
        t_side = (-b - sq) / (2 * a_safe)
        z = o[:, 2] + t_side * d[:, 2]
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side > T_MIN) & (z >= self.z0) & (z <= self.z1)
        t_side = torch.where(side_ok, t_side, torch.full_like(t_side, INF))
        tt = torch.where(side_ok, t_side, torch.zeros_like(t_side))
        n_side = torch.nn.functional.normalize(torch.stack([ox + tt * d[:, 0], oy + tt * d[:, 1], torch.zeros_like(ox)], 1), dim=1)
        # caps
        t_caps, n_caps = [], []
        for zc, nz in ((self.z1, 1.0), (self.z0, -1.0)):
            dz = d[:, 2]
            tc = (zc - o[:, 2]) / torch.where(dz.abs() < 1e-12, torch.full_like(dz, 1e-12), dz)
            px, py = ox + tc * d[:, 0], oy + tc * d[:, 1]
            ok = (tc > T_MIN) & (px**2 + py**2 <= self.r**2) & (dz * nz < 0)
            t_caps.append(torch.where(ok, tc, torch.full_like(tc, INF)))
            n_caps.append(torch.tensor([0.0, 0.0, nz]).expand_as(o))
        ts = torch.stack([t_side] + t_caps, 1)
        ns = torch.stack([n_side] + n_caps, 1)
        t, k = ts.min(1)
        n = ns[torch.arange(len(k)), k]
        return t, torch.where(torch.isfinite(t)[:, None], n, torch.zeros_like(n))


@dataclass
class Sphere:
    """Sphere of radius r around ``center`` (3 floats)."""

    center: Sequence[float]
    r: float
    material: str

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        oc = o - torch.tensor(self.center, dtype=o.dtype)
        b = (oc * d).sum(1)
        c = (oc * oc).sum(1) - self.r**2
        disc = b * b - c
        sq = torch.sqrt(disc.clamp(min=0))
        t0, t1 = -b - sq, -b + sq
        t = torch.where(t0 > T_MIN, t0, t1)
        t = torch.where((disc >= 0) & (t > T_MIN), t, torch.full_like(t, INF))
        n = torch.nn.functional.normalize(oc + t.clamp(max=1e9)[:, None] * d, dim=1)
        return t, n


@dataclass
class GroundDisk:
    """The plane z = 0 inside radius ``radius`` around the origin, normal +z (seen from above)."""

    radius: float
    material: str

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        dz = d[:, 2]
        t = -o[:, 2] / torch.where(dz.abs() < 1e-12, torch.full_like(dz, -1e-12), dz)
        x = o + t.clamp(max=1e9)[:, None] * d
        ok = (dz < 0) & (o[:, 2] > 0) & (t > T_MIN) & (x[:, 0] ** 2 + x[:, 1] ** 2 <= self.radius**2)
        t = torch.where(ok, t, torch.full_like(t, INF))
        return t, torch.tensor([0.0, 0.0, 1.0]).expand_as(o)


def cast(shapes: Sequence, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Nearest hit over ``shapes``: t [N] (inf = miss), normal [N,3], shape index [N] (-1 = miss)."""
    n_rays = o.shape[0]
    best_t = torch.full((n_rays,), INF)
    best_n = torch.zeros(n_rays, 3)
    best_i = torch.full((n_rays,), -1, dtype=torch.long)
    for i, shape in enumerate(shapes):
        t, n = shape.intersect(o, d)
        closer = t < best_t
        best_t = torch.where(closer, t, best_t)
        best_n = torch.where(closer[:, None], n, best_n)
        best_i = torch.where(closer, torch.full_like(best_i, i), best_i)
    return best_t, best_n, best_i
