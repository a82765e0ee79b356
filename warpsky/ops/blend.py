"""Blending stage: sorted per-tile Gaussians -> premultiplied image, alpha and depth."""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.blend import CORE_GRADS, FULL_GRADS, blend_backward, blend_forward, blend_forward_staged

from .binning import TileBins
from .interop import on_stream, to_warp, warp_device


class _BlendTiles(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, bins: TileBins, width, height, grad_sink):
        dev = means2d.device
        n_pix = width * height
        per_tile = bins.tile_size * bins.tile_size
        common = _common_inputs(bins, means2d, conics, colors, opacities, depths, width, height)
        if bins.num_intersections:  # every pixel is written
            rgb = torch.empty(n_pix, 3, device=dev)
            depth = torch.empty(n_pix, device=dev)
            t_final = torch.empty(n_pix, device=dev)
            last = torch.empty(n_pix, dtype=torch.int32, device=dev)
            outputs = [to_warp(rgb, wp.vec3), to_warp(depth), to_warp(t_final), to_warp(last)]
            dim = bins.tiles_x * bins.tiles_y * per_tile
            block = _forward_block(dev, per_tile)
            with on_stream(dev):
                if block is None:
                    wp.launch(blend_forward, dim=dim, inputs=common, outputs=outputs, device=warp_device(dev))
                else:
                    wp.launch_tiled(blend_forward_staged(block), dim=[dim // block], inputs=common, outputs=outputs,
                                    device=warp_device(dev), block_dim=block)
        else:
            rgb = torch.zeros(n_pix, 3, device=dev)
            depth = torch.zeros(n_pix, device=dev)
            t_final = torch.ones(n_pix, device=dev)
            last = torch.full((n_pix,), -1, dtype=torch.int32, device=dev)
        ctx.save_for_backward(means2d, conics, colors, opacities, depths, t_final, last)
        ctx.common = common  # the same views serve the backward
        ctx.bins = bins
        ctx.size = (width, height)
        ctx.grad_sink = grad_sink
        ctx.set_materialize_grads(False)  # an unused depth output comes back as None
        alpha = 1.0 - t_final
        return rgb.view(height, width, 3), alpha.view(height, width, 1), depth.view(height, width, 1)

    @staticmethod
    def backward(ctx, v_rgb, v_alpha, v_depth):
        means2d, conics, colors, opacities, depths, t_final, last = ctx.saved_tensors
        bins = ctx.bins
        width, height = ctx.size
        dev = means2d.device
        n_pix = width * height
        # the depth output's gradient and absgrad only when asked for (kernels.blend.FULL_GRADS)
        full = v_depth is not None or ctx.grad_sink is not None
        kernel, grad_vec = blend_backward(full)
        packed = torch.zeros(means2d.shape[0], FULL_GRADS if full else CORE_GRADS, device=dev)
        if bins.num_intersections and (v_rgb is not None or v_alpha is not None or v_depth is not None):
            per_tile = bins.tile_size * bins.tile_size
            block = _reduction_block(dev, per_tile)
            cot = [_cotangent(v_rgb, n_pix, 3, dev), _cotangent(v_alpha, n_pix, None, dev),
                   _cotangent(v_depth if full else None, n_pix, None, dev)]
            with on_stream(dev):
                wp.launch_tiled(
                    kernel, dim=[bins.tiles_x * bins.tiles_y * per_tile // block],
                    inputs=[
                        *ctx.common,
                        block, to_warp(t_final), to_warp(last),
                        to_warp(cot[0], wp.vec3), to_warp(cot[1]), to_warp(cot[2]), to_warp(packed, grad_vec),
                    ],
                    device=warp_device(dev), block_dim=block,
                )
        if ctx.grad_sink is not None:
            ctx.grad_sink["means2d_absgrad"] = packed[:, 10:12]
        v_depths = packed[:, 9] if v_depth is not None else None
        return packed[:, 0:2], packed[:, 2:5], packed[:, 5:8], packed[:, 8], v_depths, None, None, None, None


#: Most threads per CUDA block of the forward and of the backward. A 32x32 tile as one block of
#: 1,024 threads asks for more registers than the backward may have ("too many resources
#: requested", seen on an H200). For the backward, blocks of one warp (32 threads: 8 atomic
#: adds per Gaussian and 16x16 tile) beat whole-tile blocks: blend backward 6.97 ms against
#: 8.94 ms at 1M Gaussians, 1920x1080, H200, 2026-12-13 (tools/bench_raster.py --backward-block);
#: after exact binning, 4.20 ms (32) against 4.85 (64), 6.70 (256) and 90.4 (1: no reduction,
#: an atomic add per pixel) on an H100. Skipping, per block, Gaussians whose footprint misses
#: the block's pixels was tried and measured slower (4.93 ms with block 32): nearly every
#: listed Gaussian meets some pixel of a 16x2 block once binning is exact.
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


def _forward_block(dev: torch.device, per_tile: int) -> int | None:
    """Threads per block of the staged forward (``blend_forward_staged``) where blocks run,
    else None: the CPU's one-pixel-a-thread ``blend_forward``."""
    return _cuda_block(per_tile, FORWARD_BLOCK_MAX) if _blocks_run(dev) else None


def _common_inputs(bins: TileBins, means2d, conics, colors, opacities, depths, width: int, height: int) -> list:
    """The leading arguments shared by ``blend_forward`` and ``blend_backward``."""
    return [to_warp(bins.ranges), to_warp(bins.gauss_ids), to_warp(means2d, wp.vec2), to_warp(conics, wp.vec3),
            to_warp(colors, wp.vec3), to_warp(opacities), to_warp(depths), width, height, bins.tile_size, bins.tiles_x]


def _cotangent(g: torch.Tensor | None, n_pix: int, d: int | None, dev: torch.device) -> torch.Tensor:
    """Flattened float32 cotangent [n_pix(, d)], zeros when autograd passed None."""
    shape = (n_pix,) if d is None else (n_pix, d)
    return torch.zeros(shape, device=dev) if g is None else g.float().reshape(shape).contiguous()


def blend_tiles(means2d, conics, colors, opacities, depths, bins: TileBins, width: int, height: int, grad_sink: dict | None = None):
    """Blend binned Gaussians front to back.

    Args:
        means2d [N,2], conics [N,3], colors [N,3], opacities [N], depths [N]: float32.
        bins: the output of ``bin_gaussians`` for these Gaussians.
        grad_sink: a dict that receives ``"means2d_absgrad"`` [N,2] (sum over pixels of
            |d loss / d means2d|) during backward, for densification.

    Returns:
        rgb [H,W,3] premultiplied (no background), alpha [H,W,1] = 1 - T, depth [H,W,1] =
        sum_i w_i z_i (not normalised by alpha). Differentiable w.r.t. all Gaussian inputs.
    """
    return _BlendTiles.apply(means2d, conics, colors, opacities, depths, bins, int(width), int(height), grad_sink)
