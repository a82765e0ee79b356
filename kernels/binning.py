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

Which tiles a Gaussian touches is decided exactly, not by a bounding square: a tile is listed
when the Gaussian's footprint ellipse (``warpsky.kernels.footprint``) meets the rectangle of its
pixel centres; the candidates are the tiles of the ellipse's axis-aligned box. On the benchmark
scene (1M Gaussians, 1920x1080) this lists 0.51x the intersections of the opacity-aware square
box the radius gives.
"""

import warp as wp

from .footprint import footprint_box, footprint_level, touches_pixels


@wp.func
def touches_tile(mean: wp.vec2, conic: wp.vec3, level: float, tx: int, ty: int, tile_size: int, width: int,
                 height: int) -> bool:
    """True when the footprint meets a pixel-centre rectangle of tile (tx, ty) (clipped to the image)."""
    x0 = tx * tile_size
    y0 = ty * tile_size
    return touches_pixels(mean, conic, level, x0, wp.min(x0 + tile_size, width), y0, wp.min(y0 + tile_size, height))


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
