"""Tile binning: which Gaussians touch which image tile, sorted front to back per tile.

Pipeline (driven by ``warpsky.ops.binning``):

1. ``count_tiles``: tiles touched per Gaussian (0 when culled);
2. an inclusive prefix sum of the counts (``wp.utils.array_scan``) gives each Gaussian's end
   offset in the intersection list; the last entry is the list's length;
3. ``emit_intersections``: one int64 key per (tile, Gaussian): the tile id above the low
   ``depth_key_bits`` bits, which hold the float32 bit pattern of the (positive) depth minus the
   smallest one in the frame (positive floats' bit patterns sort like the floats, so this is
   exact); the value is the Gaussian's index;
4. ``wp.utils.radix_sort_pairs`` over the bits in use only (depth range plus tile id: at
   1M Gaussians in 1920x1080, depths 2-8, 38 bits and five 8-bit passes instead of 45 and six);
5. ``tile_ranges``: [start, end) of each tile's run in the sorted list.

Which tiles a Gaussian touches is decided exactly, not by a bounding square: a tile is listed
when the Gaussian's footprint ellipse (``warpsky.kernels.footprint``) meets the rectangle of its
pixel centres, found per row of tiles in closed form. On the benchmark scene (1M Gaussians,
1920x1080) this lists 0.51x the intersections of the opacity-aware square box the radius gives.
"""

import warp as wp

from .footprint import footprint_of, footprint_rows, row_span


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
    f = footprint_of(means2d[i], conics[i], opacities[i])
    rows = footprint_rows(f, int(radii[i]), tile_size, tiles_y)
    n = int(0)
    for ty in range(rows[0], rows[1]):
        span = row_span(f, ty, tile_size, width, height)
        n += wp.max(span[1] - span[0], 0)
    counts[i] = n


@wp.kernel
def emit_intersections(
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    radii: wp.array(dtype=wp.int32),
    depth_bits: wp.array(dtype=wp.int32),
    min_depth_bits: int,
    depth_key_bits: int,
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
    f = footprint_of(means2d[i], conics[i], opacities[i])
    rows = footprint_rows(f, int(radii[i]), tile_size, tiles_y)
    k = ends[i] - counts[i]
    low = wp.int64(depth_bits[i] - min_depth_bits)
    shift = wp.int64(depth_key_bits)
    for ty in range(rows[0], rows[1]):
        span = row_span(f, ty, tile_size, width, height)
        for tx in range(span[0], span[1]):
            keys[k] = (wp.int64(ty * tiles_x + tx) << shift) | low
            values[k] = wp.int32(i)
            k += 1


@wp.kernel
def tile_ranges(
    keys: wp.array(dtype=wp.int64),
    count: int,
    depth_key_bits: int,
    ranges: wp.array2d(dtype=wp.int32),
):
    """``ranges[t]`` = [start, end) of tile ``t`` in the sorted keys; untouched tiles keep (0, 0).

    Each entry is written by exactly one thread (the first or last of its run), so no atomics.
    """
    k = wp.tid()
    shift = wp.int64(depth_key_bits)
    tile = int(keys[k] >> shift)
    if k == 0:
        ranges[tile, 0] = 0
    else:
        prev = int(keys[k - 1] >> shift)
        if prev != tile:
            ranges[prev, 1] = k
            ranges[tile, 0] = k
    if k == count - 1:
        ranges[tile, 1] = count
