"""The track check: transient regions that hold SfM points become static.

A segmenter labels by what a thing looks like, not by whether it stays put: DeepLab calls the
Statue of Liberty a "person" (docs/masks-statue.md), so a fifth of the statue would leave the
photometric loss. Structure from motion knows better. A keypoint of a photo that is part of a
triangulated 3D point was matched, consistently with the poses, in at least one other photo
taken at another time: what it lies on stood still. People and cars move between tourist
photos, so their keypoints do not form tracks (on the Sacre Coeur's crowds: not one tracked
keypoint in any transient region; on the statue, its "person" regions hold tracked keypoints as
densely as the static regions).

The check, per photo: each connected region (8-neighbours) of transient pixels whose tracked
keypoints are at least ``min_points`` and at least ``min_ratio`` times as dense as on the
photo's static pixels is relabelled static, but for a band along its border with sky or
transient pixels (``TrackCheck.border``), where the segmenter's coarse outline may hold sky.
Sky is never relabelled: the sky's border with the
building holds tracked keypoints that belong to the building. A photo with fewer than
``min_reference`` tracked keypoints on its static pixels is left as it is (no density to
compare with).

Off by default (``warpsky prepare --track-check``): on held-out training photos of the statue it
did not gain (docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .classes import STATIC, TRANSIENT, check_label_map


@dataclass(frozen=True)
class TrackCheck:
    """Thresholds of the check (module doc). ``min_points``, ``min_ratio`` and
    ``min_reference`` were set from the statue's and the Sacre Coeur's keypoint counts before any
    training run (a region as dense as the static pixels has ratio about 1, a crowd 0);
    ``border`` after runs on held-out training photos (tools/validation_scene.py)."""

    min_points: int = 3
    min_ratio: float = 0.5
    min_reference: int = 10
    border: float = 0.01
    """Width of the band, as a fraction of the photo's longer side, along a relabelled region's
    border with sky or transient pixels that stays transient: the segmenter's outline is
    coarse (DeepLab labels at 513 px), and a static pixel there that is in fact sky would get
    the static opacity term."""

    def __post_init__(self):
        if self.min_points < 1 or self.min_reference < 1 or not self.min_ratio > 0 or not 0 <= self.border < 0.5:
            raise ValueError(f"track check thresholds must be positive (border in [0, 0.5)), got {self}")


def keypoint_pixels(keypoints: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixel indices (row, column) [K,2] int64 of keypoints [K,2] (x, y in COLMAP's convention:
    the top-left pixel's centre at (0.5, 0.5)), those outside an image of ``shape`` (H, W)
    dropped."""
    keypoints = np.asarray(keypoints, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(keypoints).all():
        raise ValueError("keypoints hold NaN or infinite coordinates")
    col, row = np.floor(keypoints[:, 0]).astype(np.int64), np.floor(keypoints[:, 1]).astype(np.int64)
    inside = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
    return np.stack([row[inside], col[inside]], axis=1)


def static_by_tracks(labels: np.ndarray, keypoints: np.ndarray, check: TrackCheck = TrackCheck()) -> tuple[np.ndarray, dict]:
    """Apply the track check to one photo's label map [H,W] uint8 (warpsky.segment.classes) with
    the photo's tracked keypoints [K,2] (x, y) [px]. Returns (the new label map, a report:
    ``regions`` relabelled, ``pixels`` relabelled, ``checked`` False when the photo had too few
    static keypoints to compare with)."""
    from scipy import ndimage

    labels = check_label_map(labels)
    rc = keypoint_pixels(keypoints, labels.shape)
    hit = labels[rc[:, 0], rc[:, 1]]
    static_pixels = int((labels == STATIC).sum())
    static_points = int((hit == STATIC).sum())
    if static_points < check.min_reference:
        return labels, {"regions": 0, "pixels": 0, "checked": False}
    regions, count = ndimage.label(labels == TRANSIENT, structure=np.ones((3, 3), dtype=bool))
    area = np.bincount(regions.reshape(-1), minlength=count + 1)
    points = np.bincount(regions[rc[:, 0], rc[:, 1]], minlength=count + 1)
    density = static_points / static_pixels
    keep = (points >= check.min_points) & (points >= check.min_ratio * density * area)
    keep[0] = False  # label 0: every pixel that is not transient
    out = labels.copy()
    flipped = keep[regions]
    out[flipped] = STATIC
    width = check.border * max(labels.shape)
    if width > 0 and flipped.any():
        near_other = ndimage.distance_transform_edt(out == STATIC) <= width  # within the band of sky / transient
        band = flipped & near_other
        out[band] = TRANSIENT
        flipped &= ~band
    return out, {"regions": int(keep.sum()), "pixels": int(flipped.sum()), "checked": True}
