"""Tile binning: which Gaussians touch which image tile, sorted front to back per tile.

Pipeline (driven by ``warpsky.ops.binning``):

1. ``count_tiles``: tiles touched per Gaussian (0 when culled);
2. an inclusive prefix sum of the counts (``wp.utils.array_scan``) gives each Gaussian's end
   offset in the intersection list; the last entry is the list's length;
3. ``emit_intersections``: one int64 key per (tile, Gaussian): tile id in the high 32 bits,
   the float32 bit pattern of the (positive) depth in the low 32 bits, which sorts like the
   depth itself; the value is the Gaussian's index;
4. ``wp.utils.radix_sort_pairs`` over the bits in use only;
5. ``tile_ranges``: [start, end) of each tile's run in the sorted list.

Which tiles a Gaussian touches is decided exactly, not by a bounding square: the blend skips a
pixel where ``o * exp(-q / 2) < 1/255``, q being the Mahalanobis form ``d^T conic d`` of the
pixel centre's offset d, so the Gaussian's footprint is the ellipse ``q <= 2 ln(255 o)``. A tile
is listed when the minimum of q over the rectangle spanned by its pixel centres is inside that
ellipse (with a small margin so that float rounding never drops a pixel the blend would draw).
The candidates are the tiles of the ellipse's axis-aligned box. On the benchmark scene
(1M Gaussians, 1920x1080) this lists 0.51x the intersections of the opacity-aware square box.
"""

import warp as wp

from .projection import ALPHA_MIN

#: relative margin on the footprint's q-threshold (float32 rounding in the blend's own q).
FOOTPRINT_MARGIN = 1.0e-3


@wp.func
def footprint_level(opacity: float) -> float:
    """q-level of the footprint ellipse ``q <= level`` of a Gaussian of ``opacity`` (with margin)."""
    t = 2.0 * wp.log(opacity / ALPHA_MIN)
    return wp.max(t, 0.0) + FOOTPRINT_MARGIN * (1.0 + t)


@wp.func
def footprint_box(mean: wp.vec2, conic: wp.vec3, level: float, radius: int, tile_size: int, tiles_x: int,
                  tiles_y: int) -> wp.vec4i:
    """Tiles [x0, x1) x [y0, y1) of the footprint ellipse's axis-aligned box (half-extents
    sqrt(level * Sigma_xx), sqrt(level * Sigma_yy) px, at most ``radius``)."""
    det = conic[0] * conic[2] - conic[1] * conic[1]
    r = float(radius)
    ex = wp.min(wp.sqrt(level * conic[2] / det), r)
    ey = wp.min(wp.sqrt(level * conic[0] / det), r)
    ts = float(tile_size)
    x0 = wp.clamp(int(wp.floor((mean[0] - ex) / ts)), 0, tiles_x)
    x1 = wp.clamp(int(wp.floor((mean[0] + ex) / ts)) + 1, 0, tiles_x)
    y0 = wp.clamp(int(wp.floor((mean[1] - ey) / ts)), 0, tiles_y)
    y1 = wp.clamp(int(wp.floor((mean[1] + ey) / ts)) + 1, 0, tiles_y)
    return wp.vec4i(x0, x1, y0, y1)


@wp.func
def edge_min(conic: wp.vec3, d_fixed: float, lo: float, hi: float, fixed_is_x: bool) -> float:
    """Minimum of q over one edge of a rectangle: the offset along one axis is ``d_fixed``,
    the other runs over [lo, hi]."""
    a = conic[0]
    b = conic[1]
    c = conic[2]
    q = float(0.0)
    if fixed_is_x:
        dy = wp.clamp(-b * d_fixed / c, lo, hi)
        q = a * d_fixed * d_fixed + 2.0 * b * d_fixed * dy + c * dy * dy
    else:
        dx = wp.clamp(-b * d_fixed / a, lo, hi)
        q = a * dx * dx + 2.0 * b * dx * d_fixed + c * d_fixed * d_fixed
    return q


@wp.func
def touches_tile(mean: wp.vec2, conic: wp.vec3, level: float, tx: int, ty: int, tile_size: int, width: int,
                 height: int) -> bool:
    """True when some point of tile (tx, ty)'s pixel-centre rectangle has q <= ``level``.

    q is convex, so its minimum over the rectangle is 0 when the mean lies inside, else on one
    of the four edges (each a 1-D quadratic, minimised in closed form and clamped).
    """
    lx = float(tx * tile_size) + 0.5 - mean[0]
    hx = float(wp.min((tx + 1) * tile_size, width)) - 0.5 - mean[0]
    ly = float(ty * tile_size) + 0.5 - mean[1]
    hy = float(wp.min((ty + 1) * tile_size, height)) - 0.5 - mean[1]
    if lx <= 0.0 and hx >= 0.0 and ly <= 0.0 and hy >= 0.0:
        return True
    q = wp.min(edge_min(conic, lx, ly, hy, True), edge_min(conic, hx, ly, hy, True))
    q = wp.min(q, wp.min(edge_min(conic, ly, lx, hx, False), edge_min(conic, hy, lx, hx, False)))
    return q <= level


@wp.kernel
def count_tiles(
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    radii: wp.array(dtype=wp.int32),
    tile_size: int,
    width: int,
    height: int,
    tiles_x: int,
    tiles_y: int,
    counts: wp.array(dtype=wp.int32),
):
    """``counts[i]``: number of tiles Gaussian ``i``'s footprint touches (0 when culled)."""
    i = wp.tid()
    counts[i] = 0
    if radii[i] <= 0:
        return
    mean = means2d[i]
    conic = conics[i]
    level = footprint_level(opacities[i])
    box = footprint_box(mean, conic, level, int(radii[i]), tile_size, tiles_x, tiles_y)
    n = int(0)
    for ty in range(box[2], box[3]):
        for tx in range(box[0], box[1]):
            if touches_tile(mean, conic, level, tx, ty, tile_size, width, height):
                n += 1
    counts[i] = n


@wp.kernel
def emit_intersections(
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    radii: wp.array(dtype=wp.int32),
    depth_bits: wp.array(dtype=wp.int32),
    ends: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    tile_size: int,
    width: int,
    height: int,
    tiles_x: int,
    tiles_y: int,
    keys: wp.array(dtype=wp.int64),
    values: wp.array(dtype=wp.int32),
):
    """Write Gaussian ``i``'s (tile, depth) keys at ``[ends[i] - counts[i], ends[i])``, for the
    same tiles, in the same order, as ``count_tiles`` counted."""
    i = wp.tid()
    if counts[i] == 0:
        return
    mean = means2d[i]
    conic = conics[i]
    level = footprint_level(opacities[i])
    box = footprint_box(mean, conic, level, int(radii[i]), tile_size, tiles_x, tiles_y)
    k = ends[i] - counts[i]
    low = wp.int64(depth_bits[i])
    for ty in range(box[2], box[3]):
        for tx in range(box[0], box[1]):
            if touches_tile(mean, conic, level, tx, ty, tile_size, width, height):
                keys[k] = (wp.int64(ty * tiles_x + tx) << wp.int64(32)) | low
                values[k] = wp.int32(i)
                k += 1


@wp.kernel
def tile_ranges(
    keys: wp.array(dtype=wp.int64),
    count: int,
    ranges: wp.array2d(dtype=wp.int32),
):
    """``ranges[t]`` = [start, end) of tile ``t`` in the sorted keys; untouched tiles keep (0, 0).

    Each entry is written by exactly one thread (the first or last of its run), so no atomics.
    """
    k = wp.tid()
    tile = int(keys[k] >> wp.int64(32))
    if k == 0:
        ranges[tile, 0] = 0
    else:
        prev = int(keys[k - 1] >> wp.int64(32))
        if prev != tile:
            ranges[prev, 1] = k
            ranges[tile, 0] = k
    if k == count - 1:
        ranges[tile, 1] = count
