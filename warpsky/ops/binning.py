"""Tile binning stage (not differentiable): per-tile, depth-sorted lists of Gaussians."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import warp as wp

from warpsky.kernels import binning as K

from .interop import on_stream, to_warp, to_warp_array, warp_device


@dataclass
class TileBins:
    """Gaussians per image tile, front to back.

    ranges [tiles_y * tiles_x, 2] int32: [start, end) of each tile's run in ``gauss_ids``;
    gauss_ids [M] int32: Gaussian index of each (tile, Gaussian) intersection, sorted by tile
    then depth; tiles_x, tiles_y: the tile grid.
    """

    ranges: torch.Tensor
    gauss_ids: torch.Tensor
    tiles_x: int
    tiles_y: int
    tile_size: int
    sort_bits: int = 0
    """Key bits the radix sort ordered (depth range plus tile id)."""

    @property
    def num_intersections(self) -> int:
        return int(self.gauss_ids.shape[0])


def bin_gaussians(means2d, conics, opacities, radii, depths, width: int, height: int, tile_size: int) -> TileBins:
    """Sort the (tile, Gaussian) intersections of projected Gaussians.

    means2d [N,2] [px], conics [N,3] [1/px^2], opacities [N], radii [N] int32 (0: culled),
    depths [N] (positive where radius > 0). A Gaussian is listed in the tiles its footprint
    ellipse touches (see ``warpsky.kernels.binning``), the pixels where the blend can draw it.
    The one host sync of a frame happens here: the intersection count (the last prefix sum) and
    the range of the visible depths' bit patterns are read back together, to size the key
    buffers (2x count, as the radix sort needs) and the sort. Everything else stays on the device.
    """
    dev = means2d.device
    wdev = warp_device(dev)
    tiles_x = (width + tile_size - 1) // tile_size
    tiles_y = (height + tile_size - 1) // tile_size
    n_tiles = tiles_x * tiles_y
    n = means2d.shape[0]
    ranges = torch.zeros(n_tiles, 2, dtype=torch.int32, device=dev)
    empty = TileBins(ranges, torch.zeros(0, dtype=torch.int32, device=dev), tiles_x, tiles_y, tile_size)
    if n == 0:
        return empty
    w_means2d = to_warp(means2d, wp.vec2)
    w_conics = to_warp(conics, wp.vec3)
    w_opacities = to_warp(opacities)
    w_radii = to_warp(radii)
    grid = [tile_size, width, height, tiles_x, tiles_y]
    counts = torch.empty(n, dtype=torch.int32, device=dev)
    ends = torch.empty(n, dtype=torch.int32, device=dev)
    with on_stream(dev):
        wp.launch(K.count_tiles, dim=n, inputs=[w_means2d, w_conics, w_opacities, w_radii, *grid],
                  outputs=[to_warp(counts)], device=wdev)
        wp.utils.array_scan(to_warp_array(counts), to_warp_array(ends), inclusive=True)
    depth_bits = depths.detach().contiguous().view(torch.int32)
    visible = radii > 0
    lowest = torch.where(visible, depth_bits, torch.iinfo(torch.int32).max).min()
    highest = torch.where(visible, depth_bits, 0).max()
    total, lowest, highest = torch.stack([ends[-1], lowest, highest]).tolist()  # the frame's one host sync
    if total == 0:
        return empty
    depth_key_bits = max(1, (highest - lowest).bit_length())
    sort_bits = depth_key_bits + max(1, (n_tiles - 1).bit_length())
    keys = torch.empty(2 * total, dtype=torch.int64, device=dev)
    ids = torch.empty(2 * total, dtype=torch.int32, device=dev)
    w_keys = to_warp_array(keys)
    w_ids = to_warp_array(ids)
    with on_stream(dev):
        wp.launch(K.emit_intersections, dim=n,
                  inputs=[w_means2d, w_conics, w_opacities, w_radii, to_warp(depth_bits), lowest, depth_key_bits,
                          to_warp(ends), to_warp(counts), *grid],
                  outputs=[w_keys, w_ids], device=wdev)
        wp.utils.radix_sort_pairs(w_keys, w_ids, total, begin_bit=0, end_bit=sort_bits)
        wp.launch(K.tile_ranges, dim=total, inputs=[w_keys, total, depth_key_bits], outputs=[to_warp(ranges)],
                  device=wdev)
    return TileBins(ranges, ids[:total], tiles_x, tiles_y, tile_size, sort_bits)
