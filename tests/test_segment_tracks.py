"""The track check (warpsky.segment.tracks): transient regions holding SfM-tracked keypoints
become static, everything else stays as the segmenter labelled it."""

import numpy as np
import pytest

from warpsky.segment.classes import SKY, STATIC, TRANSIENT
from warpsky.segment.tracks import TrackCheck, keypoint_pixels, static_by_tracks


def grid_points(rows, cols, step):
    """Keypoints (x, y) at the centres of every ``step``-th pixel of a block."""
    return np.array([(c + 0.5, r + 0.5) for r in range(rows.start, rows.stop, step) for c in range(cols.start, cols.stop, step)])


def photo():
    """A 40 x 60 label map: sky on top, a static band with a point every 4 px, and three
    transient blocks: A (as densely tracked as the static band), B (no points), C (2 points)."""
    lab = np.full((40, 60), STATIC, dtype=np.uint8)
    lab[:10] = SKY
    lab[20:30, 0:10] = TRANSIENT   # A
    lab[20:30, 20:30] = TRANSIENT  # B
    lab[20:30, 40:50] = TRANSIENT  # C
    grid = grid_points(range(0, 40), range(0, 60), 4)  # sky points too: the building's border
    in_b_or_c = (grid[:, 1] >= 20) & (grid[:, 1] < 30) & (grid[:, 0] >= 20) & (grid[:, 0] < 50)
    return lab, np.concatenate([grid[~in_b_or_c], [(42.5, 22.5), (47.5, 27.5)]])  # C: two points


def test_dense_region_becomes_static_and_the_rest_stays():
    lab, pts = photo()
    out, report = static_by_tracks(lab, pts)
    want = lab.copy()
    want[20:30, 0:10] = STATIC  # only A
    np.testing.assert_array_equal(out, want)
    assert report == {"regions": 1, "pixels": 100, "checked": True}
    assert (out == SKY).sum() == (lab == SKY).sum()  # the sky keeps its points and its label
    np.testing.assert_array_equal(lab[20:30, 0:10], TRANSIENT)  # the input is not written to


def test_the_ratio_decides_against_the_static_density():
    """Static density: 70 points on 1,500 px. A 10x10 region with 4 points has ratio
    4 / (100 * 70 / 1500) = 0.857 (kept with min_ratio 0.8, not with 0.9)."""
    lab = np.full((40, 40), STATIC, dtype=np.uint8)
    lab[0:10, 0:10] = TRANSIENT
    static = grid_points(range(12, 40), range(0, 40), 4)
    region = np.array([(1.5, 1.5), (8.5, 1.5), (1.5, 8.5), (8.5, 8.5)])
    pts = np.concatenate([static, region])
    density = len(static) / (lab == STATIC).sum()
    assert 4 / (100 * density) == pytest.approx(4 * 1500 / (100 * 70))
    assert static_by_tracks(lab, pts, TrackCheck(min_ratio=0.8))[1]["regions"] == 1
    assert static_by_tracks(lab, pts, TrackCheck(min_ratio=0.9))[1]["regions"] == 0
    assert static_by_tracks(lab, pts, TrackCheck(min_points=5, min_ratio=0.5))[1]["regions"] == 0


def test_diagonal_neighbours_are_one_region():
    lab = np.full((30, 30), STATIC, dtype=np.uint8)
    for k in range(10):
        lab[k, k] = TRANSIENT  # a diagonal line: one region under 8-neighbours
    pts = np.concatenate([grid_points(range(12, 30), range(0, 30), 3), [(k + 0.5, k + 0.5) for k in range(0, 10, 3)]])
    out, report = static_by_tracks(lab, pts)
    assert report["regions"] == 1 and (out == TRANSIENT).sum() == 0


def test_photo_with_too_few_static_points_is_left_alone():
    lab, pts = photo()
    out, report = static_by_tracks(lab, pts, TrackCheck(min_reference=len(pts) + 1))
    np.testing.assert_array_equal(out, lab)
    assert report == {"regions": 0, "pixels": 0, "checked": False}
    out, report = static_by_tracks(lab, np.zeros((0, 2)))
    assert report["checked"] is False and (out == lab).all()


def test_keypoint_pixels_follow_colmaps_pixel_centres_and_drop_outsiders():
    rc = keypoint_pixels(np.array([(0.0, 0.0), (2.5, 3.5), (2.99, 3.01), (-0.1, 1), (5.0, 1), (1, 4.0)]), (4, 5))
    np.testing.assert_array_equal(rc, [[0, 0], [3, 2], [3, 2]])


def test_bad_input_is_named():
    lab, pts = photo()
    with pytest.raises(ValueError, match="NaN"):
        static_by_tracks(lab, np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError, match=r"label map is \[H,W\]"):
        static_by_tracks(lab[None], pts)
    with pytest.raises(ValueError, match="holds 0, 1, 2"):
        static_by_tracks(lab + 3, pts)
    with pytest.raises(ValueError, match="positive"):
        TrackCheck(min_ratio=0)


def test_a_band_along_sky_and_transient_stays_transient():
    """A tracked region against the sky keeps a band of border x 200 px = 10 px transient on that
    side; its sides against static pixels become static to the edge."""
    lab = np.full((200, 200), STATIC, dtype=np.uint8)
    lab[:50] = SKY
    lab[50:100, 50:100] = TRANSIENT  # touches the sky along row 50
    pts = np.concatenate([grid_points(range(100, 200), range(0, 200), 5), grid_points(range(50, 100), range(50, 100), 5)])
    out, report = static_by_tracks(lab, pts, TrackCheck(border=0.05))
    assert report["regions"] == 1
    np.testing.assert_array_equal(out[50:60, 50:100], TRANSIENT)  # within 10 px of the sky
    np.testing.assert_array_equal(out[60:100, 50:100], STATIC)
    assert report["pixels"] == 40 * 50
    np.testing.assert_array_equal(out[:50], SKY)
    plain, r0 = static_by_tracks(lab, pts, TrackCheck(border=0))
    assert (plain[50:100, 50:100] == STATIC).all() and r0["pixels"] == 50 * 50
