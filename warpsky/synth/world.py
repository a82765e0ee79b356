"""The generated place: a textured building with columns and roofs on a paved, grassy ground,
plus per-photo transient occluders (people- and car-like shapes).

World frame: z up, metres-like units; the building's front faces -y. Albedos are linear RGB in
[0,1]; textures are procedural functions of the hit point (no image files).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .raycast import ConvexPolyhedron, GroundDisk, Sphere, VerticalCylinder

#: radius of the ground disk; rays that miss it (and everything else) see the sky.
GROUND_RADIUS = 12.0
#: unit direction towards the sun used for shading and shadows (fixed for all photos).
LIGHT_DIR = (0.45, -0.65, 0.62)
#: column x positions of the portico, its y and radius.
COLUMN_X = (-1.5, -0.75, 0.0, 0.75, 1.5)
COLUMN_Y, COLUMN_R = -1.55, 0.12


def light_dir() -> torch.Tensor:
    """LIGHT_DIR as a unit float32 tensor [3]."""
    return torch.nn.functional.normalize(torch.tensor(LIGHT_DIR), dim=0)


def static_shapes() -> list:
    """The static scene: ground, hall, portico (columns + entablature), steps, roofs, tower."""
    box = ConvexPolyhedron.box
    shapes = [
        GroundDisk(GROUND_RADIUS, "ground"),
        box((-2.0, -1.2, 0.0), (2.0, 1.2, 1.6), "wall"),  # main hall
        box((-1.9, -2.0, 0.0), (1.9, -1.2, 0.12), "stone"),  # steps
        box((-1.8, -1.75, 1.4), (1.8, -1.2, 1.6), "stone"),  # entablature over the columns
        # gable roof over the hall: ridge along x at z = 2.3, eaves at y = +-1.35, z = 1.6
        ConvexPolyhedron.from_points(
            [(1, 0, 0), (-1, 0, 0), (0, 0, -1), (0, 0.7, 1.35), (0, -0.7, 1.35)],
            [(2.1, 0, 0), (-2.1, 0, 0), (0, 0, 1.6), (0, 1.35, 1.6), (0, -1.35, 1.6)],
            "roof",
        ),
        # pediment-like roof over the portico, ridge along y
        ConvexPolyhedron.from_points(
            [(0, -1, 0), (0, 1, 0), (0, 0, -1), (0.45, 0, 1.0), (-0.45, 0, 1.0)],
            [(0, -1.8, 0), (0, -1.2, 0), (0, 0, 1.6), (1.9, 0, 1.6), (-1.9, 0, 1.6)],
            "roof",
        ),
        box((1.15, -0.35, 1.6), (1.85, 0.35, 3.1), "wall"),  # tower
        # pyramid spire on the tower, apex at (1.5, 0, 3.8)
        ConvexPolyhedron.from_points(
            [(0, 0, -1), (0.7, 0, 0.35), (-0.7, 0, 0.35), (0, 0.7, 0.35), (0, -0.7, 0.35)],
            [(0, 0, 3.1), (1.85, 0, 3.1), (1.15, 0, 3.1), (1.5, 0.35, 3.1), (1.5, -0.35, 3.1)],
            "copper",
        ),
    ]
    shapes += [VerticalCylinder(x, COLUMN_Y, COLUMN_R, 0.12, 1.4, "column") for x in COLUMN_X]
    return shapes


# ---------------------------------------------------------------- procedural textures


def _hash(*coords: torch.Tensor) -> torch.Tensor:
    """Deterministic pseudo-random value in [0,1) per integer lattice point (same shapes)."""
    h = torch.zeros_like(coords[0], dtype=torch.float64)
    for c, k in zip(coords, (127.1, 311.7, 74.7)):
        h = h + c.double() * k
    return torch.frac(torch.sin(h) * 43758.5453).float()


def value_noise(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Smooth 2D value noise in [0,1] (same shape as x, y)."""
    xi, yi = torch.floor(x), torch.floor(y)
    fx, fy = x - xi, y - yi
    ux, uy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = _hash(xi, yi), _hash(xi + 1, yi)
    c, d = _hash(xi, yi + 1), _hash(xi + 1, yi + 1)
    return (a * (1 - ux) + b * ux) * (1 - uy) + (c * (1 - ux) + d * ux) * uy


def fbm(x: torch.Tensor, y: torch.Tensor, octaves: int = 4) -> torch.Tensor:
    """Fractal sum of value noise, normalised to [0,1]."""
    total, amp, norm = torch.zeros_like(x), 1.0, 0.0
    for _ in range(octaves):
        total = total + amp * value_noise(x, y)
        norm += amp
        x, y, amp = x * 2.03 + 1.7, y * 2.03 + 9.2, amp * 0.5
    return total / norm


def _rgb(c) -> torch.Tensor:
    return torch.tensor(c, dtype=torch.float32)


def albedo(material: str, x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Linear albedo [N,3] of ``material`` at points x [N,3] with normals n [N,3]."""
    if material == "wall":
        h = torch.where(n[:, 0].abs() > 0.5, x[:, 1], x[:, 0])  # coordinate along the wall
        row = torch.floor(x[:, 2] / 0.1)
        u = h / 0.25 + 0.5 * (row % 2)
        brick = torch.floor(u)
        mortar = (torch.frac(u) < 0.06) | (torch.frac(x[:, 2] / 0.1) < 0.12)
        base = _rgb((0.72, 0.58, 0.42)) * (0.85 + 0.3 * _hash(brick, row))[:, None]
        col = torch.where(mortar[:, None], _rgb((0.86, 0.84, 0.78)), base)
        wu = torch.frac(h / 0.5)
        window = (wu > 0.3) & (wu < 0.7) & (torch.frac(x[:, 2] / 0.8) > 0.3) & (torch.frac(x[:, 2] / 0.8) < 0.85) & (n[:, 2].abs() < 0.5)
        return torch.where(window[:, None], _rgb((0.08, 0.11, 0.16)), col)
    if material == "roof":
        stripe = torch.frac((x[:, 2] + 0.3 * x[:, 0]) / 0.12) < 0.2
        base = _rgb((0.55, 0.2, 0.12)) * (0.8 + 0.35 * value_noise(x[:, 0] * 4, x[:, 1] * 4 + x[:, 2] * 4))[:, None]
        return torch.where(stripe[:, None], base * 0.6, base)
    if material == "copper":
        return _rgb((0.25, 0.52, 0.42)) * (0.8 + 0.4 * value_noise(x[:, 0] * 9, x[:, 2] * 9))[:, None]
    if material == "column":
        ang = torch.atan2(x[:, 1] - COLUMN_Y, x[:, 0] - torch.round(x[:, 0] / 0.75) * 0.75)
        flutes = 0.9 + 0.1 * torch.cos(16 * ang)
        return _rgb((0.9, 0.88, 0.84)) * flutes[:, None]
    if material == "stone":
        band = torch.frac(x[:, 2] / 0.06) < 0.15
        return torch.where(band[:, None], _rgb((0.55, 0.53, 0.5)), _rgb((0.8, 0.78, 0.72)))
    if material == "ground":
        r = torch.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2)
        tile_u, tile_v = x[:, 0] / 0.5, x[:, 1] / 0.5
        grout = (torch.frac(tile_u) < 0.05) | (torch.frac(tile_v) < 0.05)
        paving = _rgb((0.52, 0.5, 0.47)) * (0.85 + 0.3 * _hash(torch.floor(tile_u), torch.floor(tile_v)))[:, None]
        paving = torch.where(grout[:, None], _rgb((0.3, 0.29, 0.27)), paving)
        grass = _rgb((0.18, 0.36, 0.1)) * (0.7 + 0.6 * fbm(x[:, 0] * 3, x[:, 1] * 3))[:, None]
        is_grass = (r > 4.2) & ~((x[:, 0].abs() < 0.8) & (x[:, 1] < 0))  # a paved path leads to the front
        return torch.where(is_grass[:, None], grass, paving)
    raise KeyError(f"unknown material {material!r}")


# ---------------------------------------------------------------- transient occluders


def sample_transients(rng: np.random.Generator, viewmat: np.ndarray, K: np.ndarray, width: int, height: int, count: int) -> list[dict]:
    """``count`` people/cars standing on the ground in view of a camera, in front of the building.

    Foot points are ground hits of rays through random pixels of the lower 60 % of the photo,
    0.8 to 6 units from the camera and outside the building's footprint. ``viewmat`` [4,4]
    world-to-camera, ``K`` [3,3]. Each occluder is a dict: kind ("person" | "car"), position
    [x, y] of its foot point, size (height of a person, length of a car), heading (radians,
    cars), colour (linear RGB albedo).
    """
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    eye = -R.T @ t
    out = []
    for _ in range(200 * max(count, 1)):
        if len(out) >= count:
            break
        u, v = rng.uniform(0.05 * width, 0.95 * width), rng.uniform(0.4 * height, height)
        d = R.T @ np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        if d[2] >= -1e-6:
            continue
        pos = eye[:2] + d[:2] * (-eye[2] / d[2])
        dist = float(np.linalg.norm(pos - eye[:2]))
        if not 0.8 <= dist <= 6.0 or (abs(pos[0]) < 2.2 and -2.2 < pos[1] < 1.4):
            continue
        kind = "car" if rng.random() < 0.3 else "person"
        colour = _hsv_to_rgb(rng.random(), rng.uniform(0.5, 1.0), rng.uniform(0.35, 1.0))
        size = rng.uniform(0.5, 0.75) if kind == "person" else rng.uniform(0.8, 1.0)
        out.append(dict(kind=kind, position=[float(pos[0]), float(pos[1])], size=float(size),
                        heading=float(rng.uniform(0, math.pi)), colour=[float(c) for c in colour]))
    return out


def _hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def transient_shapes(occluders: list[dict]) -> tuple[list, list[torch.Tensor]]:
    """Shapes of the occluders and the albedo [3] of each shape (parallel lists)."""
    shapes, colours = [], []
    for oc in occluders:
        x, y = oc["position"]
        col = _rgb(oc["colour"])
        if oc["kind"] == "person":
            h = oc["size"]
            shapes += [VerticalCylinder(x, y, 0.16 * h, 0.0, 0.8 * h, "transient"),
                       Sphere((x, y, 0.8 * h + 0.11 * h), 0.11 * h, "transient")]
            colours += [col, _rgb((0.85, 0.65, 0.5))]
        else:
            L = oc["size"]
            c, s = math.cos(oc["heading"]), math.sin(oc["heading"])
            # an oriented box as 6 half-spaces: body, then a smaller cabin on top
            for (hl, hw, z0, z1), cc in (((L / 2, L / 4.4, 0.0, 0.3 * L), col), ((L / 3.6, L / 4.8, 0.3 * L, 0.48 * L), col * 0.5 + 0.1)):
                ax, ay = (c, s, 0.0), (-s, c, 0.0)
                normals = [ax, tuple(-v for v in ax), ay, tuple(-v for v in ay), (0, 0, 1), (0, 0, -1)]
                points = [(x + c * hl, y + s * hl, 0), (x - c * hl, y - s * hl, 0), (x - s * hw, y + c * hw, 0),
                          (x + s * hw, y - c * hw, 0), (0, 0, z1), (0, 0, z0)]
                shapes.append(ConvexPolyhedron.from_points(normals, points, "transient"))
                colours.append(cc)
    return shapes, colours
