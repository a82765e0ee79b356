"""Front-to-back alpha blending of depth-sorted Gaussians per pixel, and its hand-written adjoint.

One thread per pixel, threads grouped by image tile (thread ``tid`` of tile ``tid // tile_size^2``,
``warpsky.kernels.tiles.pixel_of``) so that a CUDA block of (part of) a tile's threads reads
that tile's Gaussian list together.

Thresholds are gsplat's: ``alpha = min(0.999, o * exp(-sigma))``; a Gaussian with
``alpha < 1/255`` (or ``sigma < 0``) is skipped; a pixel stops before the Gaussian that would
bring its transmittance to ``T <= 1e-4``. The outputs are premultiplied: colour and depth are
``sum_i w_i c_i`` and ``sum_i w_i z_i`` with ``w_i = alpha_i T_i``; the background is composed
outside (``rgb + T * background``), so its gradient is plain torch. Both forward kernels blend
with :func:`blend_step`, so they do the same float operations in the same order.

The backward walks each pixel's list back to front, recovering ``T_i`` from the saved final
``T`` by division by ``(1 - alpha_i)`` (``alpha_i <= 0.999`` keeps that division safe). Warp's
generated adjoint of the forward loop is silently wrong (loop-carried ``T``), so it is never
used: see the "Backward" section of docs/rasterizer.md.

Every kernel here takes the same leading arguments: ``tiles`` (the per-tile lists and their
grid), ``gaussians`` (means2d, conics, opacities), ``colors`` [N] RGB and ``depths`` [N]
(camera z). Image outputs are [height * width], row-major.
"""

import functools
from typing import Any

import warp as wp

from .projection import ALPHA_MIN
from .tiles import ScreenGaussians, TileLists, in_image, pixel_of

ALPHA_MAX = 0.999
T_MIN = 1.0e-4


@wp.func
def gaussian_sigma(mean: wp.vec2, conic: wp.vec3, px: float, py: float) -> wp.vec3:
    """(sigma, dx, dy): Mahalanobis half-distance from pixel centre (px, py) to ``mean``."""
    dx = mean[0] - px
    dy = mean[1] - py
    sigma = 0.5 * (conic[0] * dx * dx + conic[2] * dy * dy) + conic[1] * dx * dy
    return wp.vec3(sigma, dx, dy)


@wp.func
def alpha_at(mean: wp.vec2, conic: wp.vec3, opacity: float, px: float, py: float) -> float:
    """The Gaussian's alpha at pixel centre (px, py), 0 where the blend skips it
    (``sigma < 0`` or ``alpha < ALPHA_MIN``)."""
    sigma = gaussian_sigma(mean, conic, px, py)[0]
    alpha = wp.min(ALPHA_MAX, opacity * wp.exp(-sigma))
    if sigma < 0.0 or alpha < ALPHA_MIN:
        return 0.0
    return alpha


@wp.struct
class PixelBlend:
    """One pixel's front-to-back blend so far: transmittance ``t``, premultiplied ``rgb`` and
    ``depth``, ``last`` the index (in the tile's sorted list) of the last Gaussian blended, -1
    if none, and ``done`` 1 once the pixel takes no more Gaussians."""

    t: float
    rgb: wp.vec3
    depth: float
    last: int
    done: int


@wp.func
def pixel_start(done: int) -> PixelBlend:
    """A pixel before its first Gaussian (``done`` 1 for a pixel outside the image)."""
    s = PixelBlend()
    s.t = 1.0
    s.rgb = wp.vec3(0.0, 0.0, 0.0)
    s.depth = 0.0
    s.last = -1
    s.done = done
    return s


@wp.func
def blend_step(s: PixelBlend, alpha: float, ids: Any, j: int, k: int,
               colors: wp.array(dtype=wp.vec3), depths: wp.array(dtype=float)) -> PixelBlend:
    """``s`` after the Gaussian ``ids[j]``, index ``k`` of the tile's list, of ``alpha`` (from
    :func:`alpha_at`): unchanged when alpha is 0, done (and otherwise unchanged) when it would
    bring T to ``T_MIN`` or below, else blended. ``ids`` is the tile list itself (j = k) or a
    batch of it staged in shared memory; it and the colour and depth are read only when the
    Gaussian is blended."""
    if alpha == 0.0:
        return s
    out = s
    t_next = s.t * (1.0 - alpha)
    if t_next <= T_MIN:
        out.done = 1
        return out
    g = ids[j]
    w = alpha * s.t
    out.rgb = s.rgb + w * colors[g]
    out.depth = s.depth + w * depths[g]
    out.t = t_next
    out.last = k
    return out


@wp.struct
class BlendOutputs:
    """What the forward writes per pixel [height * width], row-major: premultiplied ``rgb``,
    ``depth`` (sum of w_i z_i), final transmittance ``t``, ``alpha`` = 1 - t (the accumulated
    opacity, an output of its own so that no separate pass makes it) and ``last``, the index
    (in the tile's sorted list) of the last Gaussian blended, -1 if none. The backward reads
    ``t`` (not 1 - alpha: that loses t's precision where t is small) and ``last``."""

    rgb: wp.array(dtype=wp.vec3)
    depth: wp.array(dtype=float)
    t: wp.array(dtype=float)
    alpha: wp.array(dtype=float)
    last: wp.array(dtype=wp.int32)


@wp.func
def store_pixel(s: PixelBlend, p: int, out: BlendOutputs):
    """Write pixel ``p``'s blend ``s`` into ``out``."""
    out.rgb[p] = s.rgb
    out.depth[p] = s.depth
    out.t[p] = s.t
    out.alpha[p] = 1.0 - s.t
    out.last[p] = wp.int32(s.last)


@wp.kernel
def blend_forward(
    tiles: TileLists,
    gaussians: ScreenGaussians,
    colors: wp.array(dtype=wp.vec3),
    depths: wp.array(dtype=float),
    out: BlendOutputs,
):
    """Blend one pixel (the CPU's kernel: one thread a pixel, reading Gaussians from global
    memory) into ``out``. Launch over ``tiles_x * tiles_y * tile_size^2`` threads."""
    pix = pixel_of(wp.tid(), tiles.grid)
    if not in_image(pix, tiles.grid):
        return
    px = float(pix[0]) + 0.5
    py = float(pix[1]) + 0.5

    s = pixel_start(0)
    for k in range(tiles.ranges[pix[2], 0], tiles.ranges[pix[2], 1]):
        g = tiles.gauss_ids[k]
        alpha = alpha_at(gaussians.means2d[g], gaussians.conics[g], gaussians.opacities[g], px, py)
        s = blend_step(s, alpha, tiles.gauss_ids, k, k, colors, depths)
        if s.done == 1:
            break
    store_pixel(s, pix[1] * tiles.grid.width + pix[0], out)


@functools.cache
def blend_forward_staged(block: int):
    """``blend_forward`` for CUDA blocks of ``block`` threads (part of one tile): the block
    walks its tile's list in batches of ``block`` Gaussians whose ids, means, conics and
    opacities it first gathers into shared memory together (one element per thread), so that a
    pixel reads them from there, not from global memory; it stops when every pixel of the block
    is done (``T`` below ``T_MIN`` or outside the image). Same arguments and outputs as
    ``blend_forward``, and the same :func:`blend_step` per Gaussian.

    Launch with ``wp.launch_tiled(dim=[num_pixels_padded // block], block_dim=block)``.
    """

    @wp.kernel(module="unique")
    def blend_forward_staged_kernel(
        tiles: TileLists,
        gaussians: ScreenGaussians,
        colors: wp.array(dtype=wp.vec3),
        depths: wp.array(dtype=float),
        out: BlendOutputs,
    ):
        blk, lane = wp.tid()
        pix = pixel_of(blk * wp.static(block) + lane, tiles.grid)
        inside = in_image(pix, tiles.grid)
        px = float(pix[0]) + 0.5
        py = float(pix[1]) + 0.5
        start = tiles.ranges[pix[2], 0]
        end = tiles.ranges[pix[2], 1]

        # the gathers take arrays, not struct fields
        gauss_ids = tiles.gauss_ids
        means2d = gaussians.means2d
        conics = gaussians.conics
        opacities = gaussians.opacities
        s = pixel_start(wp.where(inside, 0, 1))
        for batch in range((end - start + wp.static(block) - 1) // wp.static(block)):
            done = s.done  # (wp.tile takes a value, not a struct field)
            if wp.tile_sum(wp.tile(done))[0] == wp.static(block):
                break
            base = start + batch * wp.static(block)
            ids = wp.tile_load(gauss_ids, shape=(wp.static(block),), offset=(base,), storage="shared")
            s_means = wp.tile_load_indexed(means2d, indices=ids, shape=(wp.static(block),), storage="shared")
            s_conics = wp.tile_load_indexed(conics, indices=ids, shape=(wp.static(block),), storage="shared")
            s_opac = wp.tile_load_indexed(opacities, indices=ids, shape=(wp.static(block),), storage="shared")
            if s.done == 0:
                for j in range(wp.min(wp.static(block), end - base)):
                    alpha = alpha_at(s_means[j], s_conics[j], s_opac[j], px, py)
                    s = blend_step(s, alpha, ids, j, base + j, colors, depths)
                    if s.done == 1:
                        break

        if inside:
            store_pixel(s, pix[1] * tiles.grid.width + pix[0], out)

    return blend_forward_staged_kernel


#: Per-Gaussian gradients of the blend, packed so that one block reduction and one atomic add
#: per (tile, Gaussian) carry them all: [0:2] means2d, [2:5] conic, [5:8] colour, [8] opacity,
#: and in the full variant [9] depth and [10:12] |means2d| summed per pixel (absgrad).
CORE_GRADS = 9
FULL_GRADS = 12


#: The packed gradient types (CORE_GRADS and FULL_GRADS floats).
CORE_VEC = wp.types.vector(length=CORE_GRADS, dtype=float)
FULL_VEC = wp.types.vector(length=FULL_GRADS, dtype=float)

#: Sum over the 32 lanes of a warp, every component of a vector at each of the 5 shuffle steps
#: (independent shuffles, not one component's chain after another's), the total in every lane.
_WARP_SUM = """
#if defined(__CUDA_ARCH__)
constexpr int n = sizeof(x.c) / sizeof(x.c[0]);
#pragma unroll
for (int offset = 16; offset > 0; offset /= 2) {
#pragma unroll
    for (int i = 0; i < n; ++i)
        x.c[i] += __shfl_xor_sync(0xffffffffu, x.c[i], offset);
}
#endif
return x;
"""


@wp.func_native(_WARP_SUM)
def warp_sum_core(x: CORE_VEC) -> CORE_VEC:
    """The sum of ``x`` over the 32 threads of a CUDA block of one warp, by register shuffles
    (no shared memory, no barrier), in every thread; every thread of the block calls it
    together. On the CPU, ``x`` itself (a block of one thread)."""
    ...


@wp.func_native(_WARP_SUM)
def warp_sum_full(x: FULL_VEC) -> FULL_VEC:
    """:func:`warp_sum_core` of the full variant's gradients."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __any_sync(0xffffffffu, p);
#else
return p;
#endif
""")
def warp_any(p: int) -> int:
    """Nonzero in every thread when ``p`` is nonzero in any of the 32 threads of a CUDA block of
    one warp (called by all of them together); on the CPU, ``p``."""
    ...


@functools.cache
def blend_backward(full: bool, shuffles: bool):
    """The backward kernel and its packed gradient type (see CORE_GRADS/FULL_GRADS): ``full``
    also carries the depth output's gradient and the absgrad sums; without it (depth unused,
    no absgrad) the kernel neither reads depths nor reduces those three values. ``shuffles``:
    sum a block's gradients by warp shuffles (``warp_sum_core`` / ``warp_sum_full``) and skip the
    Gaussians no pixel of the block takes with :func:`warp_any` (CUDA blocks of exactly one
    warp, and one-thread blocks on the CPU, where both are the thread's own values); else with
    Warp's tile reduction (any block size, and the CPU's real blocks)."""
    grad_vec = FULL_VEC if full else CORE_VEC
    warp_sum = warp_sum_full if full else warp_sum_core

    @wp.kernel(module="unique")
    def blend_backward_kernel(
        tiles: TileLists,
        gaussians: ScreenGaussians,
        colors: wp.array(dtype=wp.vec3),
        depths: wp.array(dtype=float),
        forward: BlendOutputs,
        block: int,
        v_rgb: wp.array(dtype=wp.vec3),
        v_alpha: wp.array(dtype=float),
        v_depth: wp.array(dtype=float),
        grads: wp.array(dtype=grad_vec),
    ):
        """Gradients of one pixel's premultiplied rgb, alpha = 1 - T (and depth), summed over
        the pixels of a block before one atomic add per Gaussian into ``grads`` [N].

        ``forward`` holds the forward's outputs (it reads ``t`` and ``last``); ``v_rgb``,
        ``v_alpha`` and ``v_depth`` [height * width] are the cotangents of rgb, alpha and depth
        (``v_depth`` read only by the ``full`` kernel: any array, e.g. an empty one, for the
        other); ``grads`` [N] starts at zero.

        Launch with ``wp.launch_tiled(dim=[num_pixels_padded // block], block_dim=block)`` where
        ``block`` divides ``tile_size^2``, so that a block is part of one tile (the reduction
        spares the atomics on Gaussians that many pixels share), or is 1 (one pixel per block,
        no reduction: the CPU's choice). All threads of a block walk the tile's list together
        from the block's deepest last index, so every thread reaches each cooperative reduction.
        """
        blk, lane = wp.tid()
        pix = pixel_of(blk * block + lane, tiles.grid)
        inside = in_image(pix, tiles.grid)
        last = int(-1)
        t_final = float(1.0)
        g_rgb = wp.vec3(0.0, 0.0, 0.0)
        g_depth = float(0.0)
        g_alpha = float(0.0)
        if inside:
            p = pix[1] * tiles.grid.width + pix[0]
            last = int(forward.last[p])
            t_final = forward.t[p]
            g_rgb = v_rgb[p]
            g_alpha = v_alpha[p]
            if wp.static(full):
                g_depth = v_depth[p]
        block_last = wp.tile_max(wp.tile(last))[0]
        start = tiles.ranges[pix[2], 0]
        px = float(pix[0]) + 0.5
        py = float(pix[1]) + 0.5

        t = t_final
        behind_rgb = wp.vec3(0.0, 0.0, 0.0)  # sum over later Gaussians j of w_j c_j
        behind_depth = float(0.0)
        for step in range(block_last - start + 1):
            k = block_last - step
            g = tiles.gauss_ids[k]
            d = grad_vec()
            takes = int(0)  # whether this pixel blended Gaussian g
            if k <= last:
                cn = gaussians.conics[g]
                s = gaussian_sigma(gaussians.means2d[g], cn, px, py)
                gauss = wp.exp(-s[0])
                raw = gaussians.opacities[g] * gauss
                alpha = wp.min(ALPHA_MAX, raw)
                if s[0] >= 0.0 and alpha >= ALPHA_MIN:
                    takes = 1
                    one_minus = 1.0 - alpha
                    t = t / one_minus  # transmittance in front of Gaussian g
                    w = alpha * t
                    c = colors[g]
                    v_a = wp.dot(g_rgb, t * c - behind_rgb / one_minus) + g_alpha * t_final / one_minus
                    behind_rgb = behind_rgb + w * c
                    if wp.static(full):
                        z = depths[g]
                        v_a += g_depth * (t * z - behind_depth / one_minus)
                        behind_depth = behind_depth + w * z
                        d[9] = w * g_depth
                    v_c = w * g_rgb
                    d[5] = v_c[0]
                    d[6] = v_c[1]
                    d[7] = v_c[2]
                    if raw <= ALPHA_MAX:
                        v_sigma = -alpha * v_a
                        dx = s[1]
                        dy = s[2]
                        v_mx = v_sigma * (cn[0] * dx + cn[1] * dy)
                        v_my = v_sigma * (cn[1] * dx + cn[2] * dy)
                        d[0] = v_mx
                        d[1] = v_my
                        d[2] = v_sigma * 0.5 * dx * dx
                        d[3] = v_sigma * dx * dy
                        d[4] = v_sigma * 0.5 * dy * dy
                        d[8] = gauss * v_a
                        if wp.static(full):
                            d[10] = wp.abs(v_mx)
                            d[11] = wp.abs(v_my)
            if wp.static(shuffles):
                if warp_any(takes) != 0:  # else no pixel of the block took g: nothing to add
                    total = warp_sum(d)
                    if lane == 0:
                        wp.atomic_add(grads, g, total)
            else:
                total = wp.tile_sum(wp.tile(d, preserve_type=True))[0]
                if lane == 0 and wp.dot(total, total) > 0.0:  # no atomic for a Gaussian the block missed
                    wp.atomic_add(grads, g, total)

    return blend_backward_kernel, grad_vec
