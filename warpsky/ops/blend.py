"""Blending stage: sorted per-tile Gaussians -> premultiplied image, alpha and depth."""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.blend import (CORE_GRADS, FULL_GRADS, BlendOutputs, blend_backward, blend_forward,
                                   blend_forward_staged)

from .binning import TileBins, screen_gaussians
from .interop import on_stream, to_warp, to_warp_struct, warp_device


class _BlendTiles(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, bins: TileBins, grad_sink):
        dev = means2d.device
        n_pix = bins.width * bins.height
        shared = blend_inputs(bins, means2d, conics, colors, opacities, depths)
        if bins.num_intersections:  # every pixel is written
            out = blend_outputs(n_pix, dev)
            outputs = to_warp_struct(BlendOutputs, **out)
            dim = bins.num_pixels_padded
            block = _forward_block(dev, bins.tile_size ** 2)
            with on_stream(dev):
                if block is None:
                    wp.launch(blend_forward, dim=dim, inputs=[*shared, outputs], device=warp_device(dev))
                else:
                    wp.launch_tiled(blend_forward_staged(block), dim=[dim // block], inputs=[*shared, outputs],
                                    device=warp_device(dev), block_dim=block)
        else:
            out = dict(rgb=torch.zeros(n_pix, 3, device=dev), depth=torch.zeros(n_pix, device=dev),
                       t=torch.ones(n_pix, device=dev), alpha=torch.zeros(n_pix, device=dev),
                       last=torch.full((n_pix,), -1, dtype=torch.int32, device=dev))
            outputs = None
        ctx.save_for_backward(means2d, conics, colors, opacities, depths)  # (autograd's in-place checks)
        ctx.shared = shared  # the same views serve the backward, as do the outputs' (it reads t and last)
        ctx.outputs = outputs
        ctx.bins = bins
        ctx.grad_sink = grad_sink
        ctx.set_materialize_grads(False)  # an unused depth output comes back as None
        h, w = bins.height, bins.width
        return out["rgb"].view(h, w, 3), out["alpha"].view(h, w, 1), out["depth"].view(h, w, 1)

    @staticmethod
    def backward(ctx, v_rgb, v_alpha, v_depth):
        means2d = ctx.saved_tensors[0]
        bins = ctx.bins
        dev = means2d.device
        n_pix = bins.width * bins.height
        # the depth output's gradient and absgrad only when asked for (kernels.blend.FULL_GRADS)
        full = v_depth is not None or ctx.grad_sink is not None
        packed = torch.zeros(means2d.shape[0], FULL_GRADS if full else CORE_GRADS, device=dev)
        if bins.num_intersections and (v_rgb is not None or v_alpha is not None or v_depth is not None):
            block = _reduction_block(dev, bins.tile_size ** 2)
            kernel, grad_vec = blend_backward(full, _shuffles(dev, block))
            # the core kernel never reads v_depth: an empty array, not zeros
            cot = [_cotangent(v_rgb, n_pix, 3, dev), _cotangent(v_alpha, n_pix, None, dev),
                   _cotangent(v_depth, n_pix, None, dev) if full else torch.empty(0, device=dev)]
            with on_stream(dev):
                wp.launch_tiled(
                    kernel, dim=[bins.num_pixels_padded // block],
                    inputs=[*ctx.shared, ctx.outputs, block, to_warp(cot[0], wp.vec3), to_warp(cot[1]),
                            to_warp(cot[2]), to_warp(packed, grad_vec)],
                    device=warp_device(dev), block_dim=block,
                )
        if ctx.grad_sink is not None:
            ctx.grad_sink["means2d_absgrad"] = packed[:, 10:12]
        v_depths = packed[:, 9] if v_depth is not None else None
        return packed[:, 0:2], packed[:, 2:5], packed[:, 5:8], packed[:, 8], v_depths, None, None


#: Most threads per CUDA block of the forward and of the backward. A 32x32 tile as one block of
#: 1,024 threads asks for more registers than the backward may have ("too many resources
#: requested", seen on an H200). For the backward, blocks of one warp (32 threads: 8 atomic
#: adds per Gaussian and 16x16 tile) measured faster than 64, 256 and whole-tile blocks, and
#: far faster than no reduction at all (an atomic add per pixel); skipping, per block, the
#: Gaussians whose footprint misses the block's pixels measured slower, since nearly every
#: listed Gaussian meets some pixel of a 16x2 block once binning is exact. The figures are in
#: docs/benchmarks.md ("Closing the gap"; ``tools/bench_raster.py --backward-block``). Such a
#: block sums by warp shuffles (:func:`_shuffles`): 16-23 % less kernel time than Warp's tile
#: reduction (docs/benchmarks.md, "Fifth round").
FORWARD_BLOCK_MAX = 256
BACKWARD_BLOCK_MAX = 32


def _cuda_block(per_tile: int, limit: int) -> int:
    """Threads per CUDA block: the largest divisor of ``per_tile`` up to ``limit``, so that a
    block never straddles two tiles."""
    return max(d for d in range(1, min(per_tile, limit) + 1) if per_tile % d == 0)


def _blocks_run(dev: torch.device) -> bool:
    """Whether Warp runs real thread blocks: on CUDA, and on the CPU when
    ``wp.config.enable_cpu_blocks`` is set (the tests use it to check the CUDA kernels there)."""
    return dev.type == "cuda" or wp.config.enable_cpu_blocks


def _reduction_block(dev: torch.device, per_tile: int) -> int:
    """Threads per block of the backward: (part of) a tile where blocks run, else 1 (one pixel
    per block, no reduction: the CPU's choice)."""
    return _cuda_block(per_tile, BACKWARD_BLOCK_MAX) if _blocks_run(dev) else 1


def _shuffles(dev: torch.device, block: int) -> bool:
    """Whether the backward sums a block's gradients with ``warpsky.kernels.blend.warp_sum_core``
    (and votes with ``warp_any``): on CUDA for blocks of one whole warp (register shuffles), on
    the CPU for blocks of one thread (where both are the thread's own values: bit for bit the
    tile reduction's result, with 14-30 % less time in the backward than Warp's tile machinery
    for one thread). Other blocks (the CPU's real blocks, other CUDA sizes) take the tile
    reduction."""
    return block == (32 if dev.type == "cuda" else 1)


def _forward_block(dev: torch.device, per_tile: int) -> int | None:
    """Threads per block of the staged forward (``blend_forward_staged``) where blocks run,
    else None: the CPU's one-pixel-a-thread ``blend_forward``."""
    return _cuda_block(per_tile, FORWARD_BLOCK_MAX) if _blocks_run(dev) else None


def blend_inputs(bins: TileBins, means2d, conics, colors, opacities, depths) -> list:
    """The leading arguments of every blend kernel (``warpsky.kernels.blend``): the tile lists,
    the screen-space Gaussians, colors [N,3] and depths [N]."""
    return [bins.lists(), screen_gaussians(means2d, conics, opacities), to_warp(colors, wp.vec3), to_warp(depths)]


def blend_outputs(n_pix: int, device: torch.device, make=torch.empty) -> dict[str, torch.Tensor]:
    """Tensors for the fields of ``warpsky.kernels.blend.BlendOutputs`` over ``n_pix`` pixels,
    made by ``make`` (``torch.empty``, or e.g. a filler for tests): rgb [n_pix,3], depth, t,
    alpha [n_pix] float32 and last [n_pix] int32."""
    return dict(rgb=make((n_pix, 3), device=device), depth=make((n_pix,), device=device),
                t=make((n_pix,), device=device), alpha=make((n_pix,), device=device),
                last=make((n_pix,), dtype=torch.int32, device=device))


def _cotangent(g: torch.Tensor | None, n_pix: int, d: int | None, dev: torch.device) -> torch.Tensor:
    """Flattened float32 cotangent [n_pix(, d)], zeros when autograd passed None."""
    shape = (n_pix,) if d is None else (n_pix, d)
    return torch.zeros(shape, device=dev) if g is None else g.float().reshape(shape).contiguous()


def blend_tiles(means2d, conics, colors, opacities, depths, bins: TileBins, grad_sink: dict | None = None):
    """Blend binned Gaussians front to back into the image that ``bins`` was made for.

    Args:
        means2d [N,2] [px], conics [N,3] [1/px^2], colors [N,3], opacities [N], depths [N]
            (camera z): float32.
        bins: the output of ``bin_gaussians`` for these Gaussians.
        grad_sink: a dict that receives ``"means2d_absgrad"`` [N,2] (sum over pixels of
            |d loss / d means2d|) during backward, for densification.

    Returns:
        rgb [H,W,3] premultiplied (no background), alpha [H,W,1] = 1 - T, depth [H,W,1] =
        sum_i w_i z_i (not normalised by alpha). Differentiable w.r.t. all Gaussian inputs.
    """
    return _BlendTiles.apply(means2d, conics, colors, opacities, depths, bins, grad_sink)
