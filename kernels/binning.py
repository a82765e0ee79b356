"""Tile binning: which Gaussians touch which image tile, sorted front to back per tile.

Pipeline (driven by ``warpsky.ops.binning``):

1. ``depth_keys`` and ``wp.utils.radix_sort_pairs``: the Gaussians in depth order, front to
   back, by the bit patterns of their (positive) float32 depths, which sort like the floats
   (culled Gaussians get key 0: they touch no tile). The sort is stable: equal depths keep the
   index order.
2. ``count_tiles``: tiles touched per Gaussian, in that order (0 when culled);
3. an inclusive prefix sum of the counts (``wp.utils.array_scan``) gives each Gaussian's end
   offset in the intersection list; the last entry is the list's length;
4. ``emit_intersections``: one int32 key per (tile, Gaussian), the tile id, with the Gaussian's
   index as value, written in depth order;
5. a stable ``wp.utils.radix_sort_pairs`` over the tile id's bits only (13 bits at 1920x1080
   with 16 px tiles: two 8-bit passes over 4-byte keys), which keeps each tile's run in depth
   order. Sorting (tile, depth) 64-bit keys instead took five passes over 8-byte keys;
6. ``tile_ranges``: [start, end) of each tile's run in the sorted list.

Which tiles a Gaussian touches is decided exactly, not by a bounding square: a tile is listed
when the Gaussian's footprint ellipse (``warpsky.kernels.footprint``) meets the rectangle of its
pixel centres, found per row of tiles in closed form. On the benchmark scene (1M Gaussians,
1920x1080) this lists 0.51x the intersections of the opacity-aware square box the radius gives.
"""

import warp as wp

from .footprint import footprint_of, footprint_rows, row_span


@wp.kernel
def depth_keys(
    depth_bits: wp.array(dtype=wp.int32),
    radii: wp.array(dtype=wp.int32),
    keys: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
):
    """Sort input for the depth order: ``keys[i]`` the depth's float32 bit pattern (0 when
    culled), ``order[i] = i``."""
    i = wp.tid()
    keys[i] = wp.where(radii[i] > 0, depth_bits[i], 0)
    order[i] = i


@wp.kernel
def count_tiles(
    order: wp.array(dtype=wp.int32),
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
    """``counts[j]``: number of tiles that Gaussian ``order[j]``'s footprint touches (0 when
    culled)."""
    j = wp.tid()
    i = order[j]
    counts[j] = 0
    if radii[i] <= 0:
        return
    f = footprint_of(means2d[i], conics[i], opacities[i])
    rows = footprint_rows(f, int(radii[i]), tile_size, tiles_y)
    n = int(0)
    for ty in range(rows[0], rows[1]):
        span = row_span(f, ty, tile_size, width, height)
        n += wp.max(span[1] - span[0], 0)
    counts[j] = n


@wp.kernel
def emit_intersections(
    order: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    radii: wp.array(dtype=wp.int32),
    ends: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    tile_size: int,
    width: int,
    height: int,
    tiles_x: int,
    tiles_y: int,
    keys: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.int32),
):
    """Write Gaussian ``order[j]``'s tile ids (keys) and index (values) at
    ``[ends[j] - counts[j], ends[j])``, for the same tiles, in the same order, as
    ``count_tiles`` counted."""
    j = wp.tid()
    if counts[j] == 0:
        return
    i = order[j]
    f = footprint_of(means2d[i], conics[i], opacities[i])
    rows = footprint_rows(f, int(radii[i]), tile_size, tiles_y)
    k = ends[j] - counts[j]
    for ty in range(rows[0], rows[1]):
        span = row_span(f, ty, tile_size, width, height)
        for tx in range(span[0], span[1]):
            keys[k] = ty * tiles_x + tx
            values[k] = i
            k += 1


@wp.kernel
def tile_ranges(
    keys: wp.array(dtype=wp.int32),
    count: int,
    ranges: wp.array2d(dtype=wp.int32),
):
    """``ranges[t]`` = [start, end) of tile ``t`` in the sorted keys (tile ids); untouched
    tiles keep (0, 0).

    Each entry is written by exactly one thread (the first or last of its run), so no atomics.
    """
    k = wp.tid()
    tile = keys[k]
    if k == 0:
        ranges[tile, 0] = 0
    else:
        prev = keys[k - 1]
        if prev != tile:
            ranges[prev, 1] = k
            ranges[tile, 0] = k
    if k == count - 1:
        ranges[tile, 1] = count
