"""Tile binning: which Gaussians touch which image tile, sorted front to back per tile.

Pipeline (driven by ``warpsky.ops.binning``):

1. ``count_tiles``: tiles touched per Gaussian (its radius box, clipped to the image);
2. an inclusive prefix sum of the counts (``wp.utils.array_scan``) gives each Gaussian's end
   offset in the intersection list; the last entry is the list's length;
3. ``emit_intersections``: one int64 key per (tile, Gaussian): tile id in the high 32 bits,
   the float32 bit pattern of the (positive) depth in the low 32 bits, which sorts like the
   depth itself; the value is the Gaussian's index;
4. ``wp.utils.radix_sort_pairs`` over the bits in use only;
5. ``tile_ranges``: [start, end) of each tile's run in the sorted list.
"""

import warp as wp


@wp.func
def tile_rect(mean: wp.vec2, radius: int, tile_size: int, tiles_x: int, tiles_y: int) -> wp.vec4i:
    """Tiles [x0, x1) x [y0, y1) holding every pixel centre within ``radius`` of ``mean``."""
    r = float(radius)
    ts = float(tile_size)
    x0 = wp.clamp(int(wp.floor((mean[0] - r) / ts)), 0, tiles_x)
    x1 = wp.clamp(int(wp.floor((mean[0] + r) / ts)) + 1, 0, tiles_x)
    y0 = wp.clamp(int(wp.floor((mean[1] - r) / ts)), 0, tiles_y)
    y1 = wp.clamp(int(wp.floor((mean[1] + r) / ts)) + 1, 0, tiles_y)
    return wp.vec4i(x0, x1, y0, y1)


@wp.kernel
def count_tiles(
    means2d: wp.array(dtype=wp.vec2),
    radii: wp.array(dtype=wp.int32),
    tile_size: int,
    tiles_x: int,
    tiles_y: int,
    counts: wp.array(dtype=wp.int32),
):
    """``counts[i]``: number of tiles Gaussian ``i`` touches (0 when culled)."""
    i = wp.tid()
    counts[i] = 0
    if radii[i] > 0:
        rect = tile_rect(means2d[i], int(radii[i]), tile_size, tiles_x, tiles_y)
        counts[i] = (rect[1] - rect[0]) * (rect[3] - rect[2])


@wp.kernel
def emit_intersections(
    means2d: wp.array(dtype=wp.vec2),
    radii: wp.array(dtype=wp.int32),
    depth_bits: wp.array(dtype=wp.int32),
    ends: wp.array(dtype=wp.int32),
    tile_size: int,
    tiles_x: int,
    tiles_y: int,
    keys: wp.array(dtype=wp.int64),
    values: wp.array(dtype=wp.int32),
):
    """Write Gaussian ``i``'s (tile, depth) keys at ``[ends[i] - count, ends[i])``."""
    i = wp.tid()
    if radii[i] <= 0:
        return
    rect = tile_rect(means2d[i], int(radii[i]), tile_size, tiles_x, tiles_y)
    n = (rect[1] - rect[0]) * (rect[3] - rect[2])
    k = ends[i] - n
    low = wp.int64(depth_bits[i])
    for ty in range(rect[2], rect[3]):
        for tx in range(rect[0], rect[1]):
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
