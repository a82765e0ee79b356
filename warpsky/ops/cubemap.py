"""Cubemap lookup along world directions (differentiable), texel directions, and a torch twin.

A cubemap is a tensor [6, C, L, L] in the face order and orientation of
:mod:`warpsky.cube_faces` (the one face table; docs/cubemap.md). Lookup filtering is bilinear and
seamless across face edges and corners.

* :func:`cubemap_lookup` runs the Warp kernel (``warpsky.kernels.cubemap``) on the tensors'
  device, differentiable w.r.t. the cubemap and the directions.
* :func:`cubemap_lookup_torch` is its pure-torch twin (any float dtype; used by the tests in
  float64), which fills a one-texel border from the neighbouring faces and samples that.
* :func:`cubemap_directions` gives the unit direction of every texel centre.
* :func:`pad_cubemap` adds the seamless one-texel border that the twin samples;
  :func:`padded_rings` the same border without the corners' means, which the TV loss
  differentiates across face edges.
"""

from __future__ import annotations

import functools

import torch
import warp as wp

from warpsky.cube_faces import FACE_BASES, FACE_NAMES, cubemap_directions, face_coords, face_of, face_point, texel_grid
from warpsky.kernels.cubemap import cubemap_lookup_kernel

from .interop import on_stream, to_warp, warp_device

__all__ = ["FACE_BASES", "FACE_NAMES", "cubemap_directions", "cubemap_lookup", "cubemap_lookup_torch", "face_coords",
           "face_of", "face_point", "pad_cubemap", "padded_rings"]

@functools.lru_cache(maxsize=8)
def border_source(L: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each texel of the padded faces [6, L+2, L+2] comes from, as flat indices f L^2 + i L + j
    into the six faces [6, L, L]: (``source`` [6 (L+2)^2], ``corners`` [6 * 4] the flat padded
    positions of the corner border texels, ``corner_sources`` [6 * 4 * 3] the three texels that meet
    at each of those cube corners).

    Inner texels copy themselves. An edge border texel copies the adjacent face's texel nearest
    to the direction of the border texel's centre on the extended face plane. A corner border
    texel's own source is that rule's too, but :func:`pad_cubemap` replaces it by the mean of its
    three corner sources: its two border neighbours' and the inner corner texel's.
    """
    n = L + 2
    coords = texel_grid(n, L, 1, device, torch.float64)
    own = torch.arange(6, device=device).view(6, 1, 1).expand(6, n, n)
    dirs = face_point(own, coords)
    face = face_of(dirs)
    index = ((face_coords(face, dirs) + 1.0) * 0.5 * L).floor().long().clamp(0, L - 1)  # column, row
    source = (face * L + index[..., 1]) * L + index[..., 0]  # [6, n, n]
    corners, corner_sources = [], []
    for r, nr in ((0, 1), (n - 1, n - 2)):
        for c, nc in ((0, 1), (n - 1, n - 2)):
            corners.append(r * n + c)
            corner_sources.append(torch.stack([source[:, nr, c], source[:, r, nc], source[:, nr, nc]], dim=-1))
    faces = torch.arange(6, device=device)[:, None] * n * n
    corners = (faces + torch.tensor(corners, device=device)).reshape(-1)  # [6 * 4], face-major
    return source.reshape(-1), corners, torch.stack(corner_sources, dim=1).reshape(-1)


def _face_texels(cubemap: torch.Tensor) -> torch.Tensor:
    """[B, C, 6 L^2]: the texels of ``cubemap`` [..., 6, C, L, L] per channel, face-major (the
    flat order of :func:`border_source`'s indices); B the product of the leading dimensions."""
    six, C, L = cubemap.shape[-4:-1]
    return cubemap.reshape(-1, six, C, L * L).transpose(1, 2).reshape(-1, C, six * L * L)


def _rings(texels: torch.Tensor, L: int) -> torch.Tensor:
    """[B, C, 6 (L+2)^2]: the padded faces of :func:`_face_texels`' ``texels``, every border
    texel from its ``border_source`` (the corners not yet the cube corners' means)."""
    return texels.index_select(-1, border_source(L, texels.device)[0])


def padded_rings(cubemap: torch.Tensor) -> torch.Tensor:
    """[B, C, 6, L+2, L+2] (B the product of the leading dimensions, channel-major): every face of
    ``cubemap`` [..., 6, C, L, L] with its one-texel border ring of edge texels taken from the
    adjacent faces, as in :func:`pad_cubemap`, but each ring's four corner texels not the cube
    corners' means (each holds one neighbouring texel): for readers of the edges only, as the
    TV loss. One copy and one gather (pure torch, differentiable)."""
    L = cubemap.shape[-1]
    return _rings(_face_texels(cubemap), L).unflatten(-1, (6, L + 2, L + 2))


def pad_cubemap(cubemap: torch.Tensor) -> torch.Tensor:
    """[..., 6, C, L+2, L+2]: ``cubemap`` [..., 6, C, L, L] with a one-texel border ring taken
    from the adjacent faces (pure torch, differentiable).

    Edge border texels are the adjacent faces' edge texels; a corner border texel is the mean of
    the three texels that meet at that cube corner. Bilinear filtering of the padded faces is
    the seamless lookup; differences across the border ring are differences across face edges.
    Two gathers and one scatter of precomputed indices (a few ops, whatever L).
    """
    *lead, six, C, L, _ = cubemap.shape
    n = L + 2
    _, corners, corner_sources = border_source(L, cubemap.device)
    texels = _face_texels(cubemap)
    three = texels.index_select(-1, corner_sources).unflatten(-1, (-1, 3))  # [B, C, 24, 3]
    mean = (three[..., 0] + three[..., 1] + three[..., 2]) / 3.0
    out = _rings(texels, L).index_copy(-1, corners, mean)
    return out.unflatten(-1, (six, n, n)).transpose(1, 2).reshape(*lead, six, C, n, n)


def cubemap_lookup_torch(directions: torch.Tensor, cubemap: torch.Tensor) -> torch.Tensor:
    """Pure-torch twin of :func:`cubemap_lookup`: features [P, C] (dtype of ``cubemap``)."""
    _check(directions, cubemap, dtype=None)
    d = directions.to(cubemap.dtype)
    L = cubemap.shape[-1]
    face = face_of(d)
    xy = (face_coords(face, d) + 1.0) * 0.5 * L + 0.5  # padded texel coordinates, centres at integers
    x0y0 = xy.detach().floor()
    fx, fy = (xy - x0y0).unbind(-1)
    j0, i0 = x0y0.long().unbind(-1)
    p = pad_cubemap(cubemap)

    def tap(di: int, dj: int) -> torch.Tensor:
        return p[face, :, i0 + di, j0 + dj]  # [P, C]

    fx, fy = fx.unsqueeze(-1), fy.unsqueeze(-1)
    top = (1 - fx) * tap(0, 0) + fx * tap(0, 1)
    bottom = (1 - fx) * tap(1, 0) + fx * tap(1, 1)
    return (1 - fy) * top + fy * bottom


def _check(directions: torch.Tensor, cubemap: torch.Tensor, dtype: torch.dtype | None, values: bool = True) -> None:
    """ValueError naming the argument for wrong shapes, dtypes, devices, and (with ``values``,
    at the cost of one host sync) non-finite values or zero directions."""
    if not isinstance(directions, torch.Tensor) or directions.ndim != 2 or directions.shape[1] != 3:
        raise ValueError(f"directions must be a tensor [P, 3], got {getattr(directions, 'shape', type(directions))}")
    if not isinstance(cubemap, torch.Tensor) or cubemap.ndim != 4 or cubemap.shape[0] != 6:
        raise ValueError(f"cubemap must be a tensor [6, C, L, L], got {getattr(cubemap, 'shape', type(cubemap))}")
    if cubemap.shape[2] != cubemap.shape[3] or cubemap.shape[2] < 1 or cubemap.shape[1] < 1:
        raise ValueError(f"cubemap faces must be square with C >= 1, got {tuple(cubemap.shape)}")
    if dtype is not None and (directions.dtype != dtype or cubemap.dtype != dtype):
        raise ValueError(f"directions and cubemap must be {dtype}, got {directions.dtype} and {cubemap.dtype}")
    if not (directions.is_floating_point() and cubemap.is_floating_point()):
        raise ValueError("directions and cubemap must be floating point")
    if directions.device != cubemap.device:
        raise ValueError(f"directions ({directions.device}) and cubemap ({cubemap.device}) must share a device")
    if not values:
        return
    bad_cube, bad_dirs, zero_dirs = torch.stack(
        [
            ~torch.isfinite(cubemap).all(),
            ~torch.isfinite(directions).all(),
            (directions.abs().amax(dim=1) == 0).any() if directions.shape[0] else torch.zeros((), dtype=torch.bool, device=directions.device),
        ]
    ).tolist()
    if bad_cube:
        raise ValueError("cubemap contains NaN or Inf")
    if bad_dirs:
        raise ValueError("directions contain NaN or Inf")
    if zero_dirs:
        raise ValueError("directions contain a zero vector")


class _CubemapLookup(torch.autograd.Function):
    @staticmethod
    def forward(ctx, directions: torch.Tensor, cubemap: torch.Tensor) -> torch.Tensor:
        directions = directions.detach().contiguous()
        cubemap = cubemap.detach()  # read with its strides: no copy of a permuted view (the sky MLP's output)
        out = torch.empty(directions.shape[0], cubemap.shape[1], dtype=torch.float32, device=cubemap.device)
        if out.numel():
            with on_stream(out.device):
                wp.launch(cubemap_lookup_kernel, dim=out.shape, inputs=_views(directions, cubemap),
                          outputs=[to_warp(out)], device=warp_device(out.device))
        ctx.save_for_backward(directions, cubemap, out)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        directions, cubemap, out = ctx.saved_tensors
        # where no directions' gradient is asked (the sky rays of training), its adjoint array
        # is null, which Warp's generated adjoint skips (no writes, no zero fill)
        wanted = ctx.needs_input_grad[0]
        grad_dirs = torch.zeros_like(directions) if wanted else None
        grad_cube = torch.zeros_like(cubemap)  # in the cubemap's layout where it is dense, else contiguous
        if out.numel():
            # the kernel's generated adjoint (straight-line code, warpsky.kernels.cubemap), which
            # accumulates into grad_cube (and grad_dirs where asked)
            with on_stream(out.device):
                wp.launch(cubemap_lookup_kernel, dim=out.shape, inputs=_views(directions, cubemap),
                          outputs=[to_warp(out)], adj_inputs=_views(grad_dirs, grad_cube),
                          adj_outputs=[to_warp(grad_out)], adjoint=True, device=warp_device(out.device))
        return grad_dirs, grad_cube


def _views(directions: torch.Tensor | None, cubemap: torch.Tensor) -> list:
    """The kernel's Warp views (descriptors, :func:`~warpsky.ops.interop.to_warp`) of directions
    [P] vec3 (None: a null array) and a cubemap [6, C, L, L] with its strides (which the kernel
    indexes through; contiguous where Warp cannot view them)."""
    return [to_warp(directions, wp.vec3) if directions is not None else None, to_warp(cubemap, wp.float32, strided=True)]


def cubemap_lookup(directions: torch.Tensor, cubemap: torch.Tensor, validate: bool = True) -> torch.Tensor:
    """Seamless bilinear lookup: features [P, C] of ``cubemap`` [6, C, L, L] along world
    ``directions`` [P, 3] (any non-zero length). Both float32 on one device ("cpu" or "cuda:N").

    Differentiable w.r.t. both inputs. Raises ValueError naming the argument for wrong shapes,
    dtypes or devices, and with ``validate`` (one host sync; off in training loops, as in
    :func:`warpsky.rasterize`) for NaN/Inf values and zero directions.
    """
    _check(directions, cubemap, dtype=torch.float32, values=validate)
    return _CubemapLookup.apply(directions, cubemap)
