"""The sum of squared differences of a cubemap's TV pairs, inside its faces and across their
edges (differentiable), and its torch twin: the TV term of the sky-aware loss
(:func:`warpsky.losses.total_variation`).

* :func:`cube_tv` runs the Warp kernels (``warpsky.kernels.tv``) on the cubemap's device,
  reading the padded faces' border straight from the cubemap: one launch and one sum forward,
  one launch backward (no atomics), exact in float32; a thread takes a row on the CPU, a texel
  on CUDA (:func:`columns_per_thread`). It replaced a gather of the padded
  faces (a copy into face-major order, an index_select, and their backward: zeros, an
  index_add and a copy) before kernels on the gathered rings; before those, a 2 x 2
  convolution, which cuDNN ran in TF32 on CUDA (10 mantissa bits before the difference of two
  close values) and which cost about 0.7 ms a method step with its layout conversions
  (docs/benchmarks.md, "Fifth round"). On the CPU (2-core VM, 2026-12-25) the default sky's
  8 x 256^2 texels take 12 ms forward and 42 ms forward and backward, against 23 and 51 ms for
  the gathered rings.
* :func:`ring_tv_torch` is the twin on the padded faces of
  :func:`~warpsky.ops.cubemap.padded_rings` (any float dtype; the float64 path and the tests').
"""

from __future__ import annotations

import functools

import torch
import warp as wp

from warpsky.kernels.tv import cube_tv_backward, cube_tv_rows

from .cubemap import border_source
from .interop import on_stream, to_warp, warp_device


@functools.lru_cache(maxsize=8)
def _tables(L: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """int32 (``source`` [6 (L+2)^2]: the face texel each padded position copies
    (``border_source``); ``copies`` [6 L^2, K]: the border positions (not the ring corners,
    which are in no pair) that copy each face texel, -1 past the last)."""
    source = border_source(L, device)[0]
    n = L + 2
    a, b = torch.arange(n, device=device).view(n, 1), torch.arange(n, device=device).view(1, n)
    border = ((a == 0) | (a == n - 1)) ^ ((b == 0) | (b == n - 1))  # the ring minus its corners
    positions = (torch.arange(6, device=device).view(6, 1, 1) * n * n + a * n + b)[border.expand(6, n, n)]
    texels = source[positions]
    order = torch.argsort(texels, stable=True)
    texels, positions = texels[order], positions[order]
    first = torch.searchsorted(texels, texels)  # each copy's rank among its texel's copies
    rank = torch.arange(texels.numel(), device=device) - first
    copies = torch.full((6 * L * L, int(rank.max()) + 1), -1, dtype=torch.int64, device=device)
    copies[texels, rank] = positions
    return source.to(torch.int32), copies.to(torch.int32)


def columns_per_thread(device: torch.device, columns: int) -> int:
    """Columns of a row that one thread of the TV kernels takes (``warpsky.kernels.tv``): the
    whole row of ``columns`` on the CPU (its kernels pay per thread), one on CUDA (a thread a
    row there left the card nearly idle: 0.82 ms a method step for the default sky on an H200,
    2026-12-25)."""
    return columns if device.type == "cpu" else 1


class _CubeTV(torch.autograd.Function):
    @staticmethod
    def forward(ctx, faces: torch.Tensor, scale: float) -> torch.Tensor:
        faces = faces.detach().contiguous()  # [B 6, C, L, L]
        m, L = faces.shape[0] * faces.shape[1], faces.shape[-1]
        source, copies = _tables(L, faces.device)
        span = columns_per_thread(faces.device, L + 1)
        partial = torch.empty(m, L + 1, -(-(L + 1) // span), dtype=torch.float32, device=faces.device)
        with on_stream(faces.device):
            wp.launch(cube_tv_rows, dim=partial.shape, inputs=[to_warp(faces), to_warp(source), float(scale), span],
                      outputs=[to_warp(partial)], device=warp_device(faces.device))
        ctx.save_for_backward(faces, source, copies)
        ctx.scale = float(scale)
        return partial.sum()

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        faces, source, copies = ctx.saved_tensors
        grad = torch.empty_like(faces)  # every texel written once
        L = faces.shape[-1]
        span = columns_per_thread(faces.device, L)
        with on_stream(faces.device):
            wp.launch(cube_tv_backward, dim=(faces.shape[0] * faces.shape[1], L, -(-L // span)),
                      inputs=[to_warp(faces), to_warp(source), to_warp(copies), ctx.scale, span,
                              to_warp(grad_out.float().reshape(1))],
                      outputs=[to_warp(grad)], device=warp_device(faces.device))
        return grad, None


def check_cubemaps(cubemap: torch.Tensor) -> None:
    """ValueError unless ``cubemap`` is cubemaps [..., 6, C, L, L] (square faces)."""
    if cubemap.ndim < 4 or cubemap.shape[-4] != 6 or cubemap.shape[-1] != cubemap.shape[-2]:
        raise ValueError(f"cubemap must be [..., 6, C, L, L], got {tuple(cubemap.shape)}")


def cube_tv(cubemap: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """``scale`` times the sum over the cubemaps [..., 6, C, L, L] (float32, any device) of the
    squared differences of their TV pairs, inside each face and across its edges
    (``warpsky.kernels.tv``; the same pairs as :func:`ring_tv_torch` of their
    :func:`~warpsky.ops.cubemap.padded_rings`), the scale applied in the kernels (no op for it):
    [] float32, differentiable w.r.t. ``cubemap``. No host sync. ValueError for a shape that is
    not cubemaps or a dtype other than float32."""
    check_cubemaps(cubemap)
    if cubemap.dtype != torch.float32:
        raise ValueError(f"cube_tv takes a float32 cubemap (ring_tv_torch any float dtype), got {cubemap.dtype}")
    return _CubeTV.apply(cubemap.reshape(-1, *cubemap.shape[-3:]), scale)


def ring_tv_torch(rings: torch.Tensor) -> torch.Tensor:
    """Sum over the M rings [M, L+2, L+2] (padded faces, any float dtype) of the squared
    differences of their TV pairs: the differences of two slices each direction.
    ValueError for a shape that is not M padded faces."""
    if rings.ndim != 3 or rings.shape[1] != rings.shape[2] or rings.shape[1] < 3:
        raise ValueError(f"rings must be [M, L+2, L+2] with L >= 1, got {tuple(rings.shape)}")
    h = rings[:, 1:-1, 1:] - rings[:, 1:-1, :-1]
    v = rings[:, 1:, 1:-1] - rings[:, :-1, 1:-1]
    return h.square().sum() + v.square().sum()
