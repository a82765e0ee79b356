"""Look at a scene before training and model only what it requires.

:func:`profile_scene` measures a few facts of a :class:`~warpsky.data.Scene`'s training photos;
:func:`choose` turns them into choices, each with the reason a person can read:

- the sky module, only when the photos show sky (pseudo masks: share of sky pixels);
- appearance modelling, only when the appearance varies between photos: the spread, over
  photos, of each photo's gain against the sparse points' colours (median over the points
  that the photo sees on static pixels, of log(photo colour) - log(point colour));
- the SH degree, from the number of training photos (view-dependent terms need views from
  many directions to be constrained);
- the cubemap side, from the photos' angular resolution (a texel no larger than a pixel);
- the cap on the number of Gaussians, from the number of training pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: below this share of sky pixels the sky module is left out.
MIN_SKY_FRACTION = 0.02
#: below this spread of per-photo log gains (about 5 % in gain) appearance is not modelled.
MIN_APPEARANCE_SPREAD = 0.05
#: one Gaussian per this many training pixels at most, within [CAP_MIN, CAP_MAX].
PIXELS_PER_GAUSSIAN = 4
CAP_MIN, CAP_MAX = 10_000, 3_000_000
#: bounds on the cubemap side.
CUBEMAP_MIN, CUBEMAP_MAX = 16, 256


@dataclass(frozen=True)
class SceneProfile:
    """What :func:`choose` needs to know of a scene.

    photos: training photos; sampled: how many were read to measure the rest; sky_fraction:
    mean share of sky pixels in them; appearance_spread: largest (over RGB) standard deviation
    over photos of the per-photo log gain (natural log); pixel_angle: median angular size of a
    pixel [rad]; train_pixels: pixels of all training photos as loaded; points: sparse points.
    """

    photos: int
    sampled: int
    sky_fraction: float
    appearance_spread: float
    pixel_angle: float
    train_pixels: int
    points: int


@dataclass(frozen=True)
class Choice:
    """One decision: the value and why."""

    value: object
    reason: str


def photo_log_gain(image: torch.Tensor, static: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor,
                   points: torch.Tensor, colors: torch.Tensor) -> torch.Tensor | None:
    """Median over the points seen on static pixels of log(image colour / point colour), [3];
    None when fewer than 20 points qualify. image [H,W,3] in [0,1], static [H,W] bool,
    viewmat [4,4], K [3,3], points [M,3], colors [M,3] in [0,1].

    A point counts as seen when it lies within 10 % of the nearest point's depth in its cell of
    a coarse grid (about 24 cells across the shorter side): points hidden behind nearer surfaces
    would otherwise read the colour of what hides them."""
    h, w = static.shape
    cam = points @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    front = z > 1e-6
    uv = cam[front, :2] / z[front, None] @ K[:2, :2].T + K[:2, 2]
    col = torch.floor(uv[:, 0]).long()
    row = torch.floor(uv[:, 1]).long()
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    col, row, ref, depth = col[inside], row[inside], colors[front][inside], z[front][inside]
    cell = max(1, min(h, w) // 24)
    cells = (row // cell) * (w // cell + 1) + col // cell
    nearest = torch.full((int(cells.max()) + 1 if cells.numel() else 1,), float("inf")).scatter_reduce(
        0, cells, depth, reduce="amin")
    keep = static[row, col] & (depth <= 1.1 * nearest[cells])
    if int(keep.sum()) < 20:
        return None
    eps = 1.0 / 255.0
    ratio = torch.log(image[row[keep], col[keep]] + eps) - torch.log(ref[keep] + eps)
    return ratio.median(dim=0).values


def profile_scene(scene, max_photos: int = 24) -> SceneProfile:
    """Measure ``scene`` (a warpsky.data.Scene with masks) from at most ``max_photos`` evenly
    spaced training photos."""
    train = scene.indices("train")
    if not train:
        raise ValueError(f"scene {scene.root} has no training photos")
    if not scene.has_masks:
        raise ValueError(f"scene {scene.root} has no pseudo masks (masks/); run `warpsky prepare` first")
    picked = [train[i] for i in np.linspace(0, len(train) - 1, min(max_photos, len(train))).round().astype(int)]
    sky, gains = [], []
    for i in dict.fromkeys(picked):
        item = scene[i]
        sky.append(float(item["sky"].float().mean()))
        gain = photo_log_gain(item["image"], item["static"], item["viewmat"], item["K"], scene.points, scene.colors)
        if gain is not None:
            gains.append(gain)
    spread = float(torch.stack(gains).std(dim=0, unbiased=False).max()) if len(gains) >= 2 else 0.0
    views = [scene.views[i] for i in train]
    return SceneProfile(
        photos=len(train),
        sampled=len(sky),
        sky_fraction=float(np.mean(sky)),
        appearance_spread=spread,
        pixel_angle=float(np.median([1.0 / float(v.K[0, 0]) for v in views])),
        train_pixels=sum(v.width * v.height for v in views),
        points=int(scene.points.shape[0]),
    )


def choose(p: SceneProfile) -> dict[str, Choice]:
    """The modelling choices for a scene of profile ``p`` (keys: sky_module,
    appearance, sh_degree, cubemap_size, cap_max)."""
    sky = p.sky_fraction >= MIN_SKY_FRACTION
    appearance = p.appearance_spread >= MIN_APPEARANCE_SPREAD
    degree = 3 if p.photos >= 30 else 2 if p.photos >= 15 else 1 if p.photos >= 6 else 0
    wanted = 2 ** math.ceil(math.log2(2.0 / p.pixel_angle))
    side = min(CUBEMAP_MAX, max(CUBEMAP_MIN, wanted))
    bound = "" if side == wanted else f", {'capped at' if side < wanted else 'raised to'} {side}"
    cap = min(CAP_MAX, max(CAP_MIN, p.train_pixels // PIXELS_PER_GAUSSIAN))
    return {
        "sky_module": Choice(sky, f"sky covers {100 * p.sky_fraction:.1f}% of the pixels "
                                  f"({'>=' if sky else '<'} {100 * MIN_SKY_FRACTION:.0f}%)"),
        "appearance": Choice(appearance, f"per-photo gains spread by {p.appearance_spread:.3f} in log "
                                         f"({'>=' if appearance else '<'} {MIN_APPEARANCE_SPREAD})"),
        "sh_degree": Choice(degree, f"{p.photos} training photos (degree 3 from 30, 2 from 15, 1 from 6)"),
        "cubemap_size": Choice(side, f"a pixel spans {math.degrees(p.pixel_angle) * 60:.1f} arcmin; texels no larger "
                                     f"need faces of {wanted}{bound}"),
        "cap_max": Choice(cap, f"{p.train_pixels:,} training pixels, one Gaussian per {PIXELS_PER_GAUSSIAN} at most "
                               f"(within {CAP_MIN:,}..{CAP_MAX:,})"),
    }


def describe(choices: dict[str, Choice], overrides: dict[str, object] | None = None) -> str:
    """Lines 'name = value  (reason)' for printing, marking values the user overrode."""
    overrides = overrides or {}
    lines = []
    for name, c in choices.items():
        if name in overrides:
            lines.append(f"  {name} = {overrides[name]}  (set by you; the scene suggests {c.value}: {c.reason})")
        else:
            lines.append(f"  {name} = {c.value}  ({c.reason})")
    return "\n".join(lines)
