"""Front-to-back alpha blending of depth-sorted Gaussians per pixel, and its hand-written adjoint.

One thread per pixel, threads grouped by image tile (thread ``tid`` of tile ``tid // tile_size^2``)
so that a CUDA block of ``tile_size^2`` threads reads one tile's Gaussian list together.

Thresholds are gsplat's: ``alpha = min(0.999, o * exp(-sigma))``; a Gaussian with
``alpha < 1/255`` (or ``sigma < 0``) is skipped; a pixel stops before the Gaussian that would
bring its transmittance to ``T <= 1e-4``. The outputs are premultiplied: colour and depth are
``sum_i w_i c_i`` and ``sum_i w_i z_i`` with ``w_i = alpha_i T_i``; the background is composed
outside (``rgb + T * background``), so its gradient is plain torch.

The backward walks each pixel's list back to front, recovering ``T_i`` from the saved final
``T`` by division by ``(1 - alpha_i)`` (``alpha_i <= 0.999`` keeps that division safe). Warp's
generated adjoint of the forward loop is silently wrong (loop-carried ``T``), so it is never
used: see docs/architecture.md.
"""

import functools

import warp as wp

from .projection import ALPHA_MIN

ALPHA_MAX = 0.999
T_MIN = 1.0e-4


@wp.func
def pixel_of(tid: int, tile_size: int, tiles_x: int) -> wp.vec3i:
    """(x, y, tile) of thread ``tid``: tiles row-major, pixels row-major inside a tile."""
    per_tile = tile_size * tile_size
    tile = tid // per_tile
    local = tid - tile * per_tile
    x = (tile % tiles_x) * tile_size + local % tile_size
    y = (tile // tiles_x) * tile_size + local // tile_size
    return wp.vec3i(x, y, tile)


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


@wp.kernel
def blend_forward(
    ranges: wp.array2d(dtype=wp.int32),
    gauss_ids: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    depths: wp.array(dtype=float),
    width: int,
    height: int,
    tile_size: int,
    tiles_x: int,
    out_rgb: wp.array(dtype=wp.vec3),
    out_depth: wp.array(dtype=float),
    out_t: wp.array(dtype=float),
    out_last: wp.array(dtype=wp.int32),
):
    """Blend one pixel (the CPU's kernel: one thread a pixel, reading Gaussians from global
    memory); writes premultiplied rgb, depth, final transmittance and the index (in the sorted
    list) of the last Gaussian blended, -1 if none. Outputs are [H*W], row-major."""
    pix = pixel_of(wp.tid(), tile_size, tiles_x)
    x = pix[0]
    y = pix[1]
    if x >= width or y >= height:
        return
    px = float(x) + 0.5
    py = float(y) + 0.5

    t = float(1.0)
    rgb = wp.vec3(0.0, 0.0, 0.0)
    depth = float(0.0)
    last = int(-1)
    for k in range(ranges[pix[2], 0], ranges[pix[2], 1]):
        g = gauss_ids[k]
        alpha = alpha_at(means2d[g], conics[g], opacities[g], px, py)
        if alpha == 0.0:
            continue
        t_next = t * (1.0 - alpha)
        if t_next <= T_MIN:
            break
        w = alpha * t
        rgb = rgb + w * colors[g]
        depth = depth + w * depths[g]
        t = t_next
        last = k

    p = y * width + x
    out_rgb[p] = rgb
    out_depth[p] = depth
    out_t[p] = t
    out_last[p] = wp.int32(last)


@functools.cache
def blend_forward_staged(block: int):
    """``blend_forward`` for CUDA blocks of ``block`` threads (part of one tile): the block
    walks its tile's list in batches of ``block`` Gaussians whose ids, means, conics and
    opacities it first gathers into shared memory together (one element per thread), so that a
    pixel reads them from there, not from global memory; it stops when every pixel of the block
    is done (``T`` below ``T_MIN`` or outside the image). Same outputs, same float operations in
    the same order, as ``blend_forward``.

    Launch with ``wp.launch_tiled(dim=[num_pixels_padded // block], block_dim=block)``.
    """

    @wp.kernel(module="unique")
    def blend_forward_staged_kernel(
        ranges: wp.array2d(dtype=wp.int32),
        gauss_ids: wp.array(dtype=wp.int32),
        means2d: wp.array(dtype=wp.vec2),
        conics: wp.array(dtype=wp.vec3),
        colors: wp.array(dtype=wp.vec3),
        opacities: wp.array(dtype=float),
        depths: wp.array(dtype=float),
        width: int,
        height: int,
        tile_size: int,
        tiles_x: int,
        out_rgb: wp.array(dtype=wp.vec3),
        out_depth: wp.array(dtype=float),
        out_t: wp.array(dtype=float),
        out_last: wp.array(dtype=wp.int32),
    ):
        blk, lane = wp.tid()
        pix = pixel_of(blk * wp.static(block) + lane, tile_size, tiles_x)
        x = pix[0]
        y = pix[1]
        inside = x < width and y < height
        px = float(x) + 0.5
        py = float(y) + 0.5
        start = ranges[pix[2], 0]
        end = ranges[pix[2], 1]

        t = float(1.0)
        rgb = wp.vec3(0.0, 0.0, 0.0)
        depth = float(0.0)
        last = int(-1)
        done = int(0)
        if not inside:
            done = 1
        for batch in range((end - start + wp.static(block) - 1) // wp.static(block)):
            if wp.tile_sum(wp.tile(done))[0] == wp.static(block):
                break
            base = start + batch * wp.static(block)
            ids = wp.tile_load(gauss_ids, shape=(wp.static(block),), offset=(base,), storage="shared")
            s_means = wp.tile_load_indexed(means2d, indices=ids, shape=(wp.static(block),), storage="shared")
            s_conics = wp.tile_load_indexed(conics, indices=ids, shape=(wp.static(block),), storage="shared")
            s_opac = wp.tile_load_indexed(opacities, indices=ids, shape=(wp.static(block),), storage="shared")
            if done == 0:
                for j in range(wp.min(wp.static(block), end - base)):
                    alpha = alpha_at(s_means[j], s_conics[j], s_opac[j], px, py)
                    if alpha == 0.0:
                        continue
                    t_next = t * (1.0 - alpha)
                    if t_next <= T_MIN:
                        done = 1
                        break
                    g = ids[j]
                    w = alpha * t
                    rgb = rgb + w * colors[g]
                    depth = depth + w * depths[g]
                    t = t_next
                    last = base + j

        if inside:
            p = y * width + x
            out_rgb[p] = rgb
            out_depth[p] = depth
            out_t[p] = t
            out_last[p] = wp.int32(last)

    return blend_forward_staged_kernel


#: Per-Gaussian gradients of the blend, packed so that one block reduction and one atomic add
#: per (tile, Gaussian) carry them all: [0:2] means2d, [2:5] conic, [5:8] colour, [8] opacity,
#: and in the full variant [9] depth and [10:12] |means2d| summed per pixel (absgrad).
CORE_GRADS = 9
FULL_GRADS = 12


@functools.cache
def blend_backward(full: bool):
    """The backward kernel and its packed gradient type (see CORE_GRADS/FULL_GRADS): ``full``
    also carries the depth output's gradient and the absgrad sums; without it (depth unused,
    no absgrad) the kernel neither reads depths nor reduces those three values."""
    grad_vec = wp.types.vector(length=FULL_GRADS if full else CORE_GRADS, dtype=float)

    @wp.kernel(module="unique")
    def blend_backward_kernel(
        ranges: wp.array2d(dtype=wp.int32),
        gauss_ids: wp.array(dtype=wp.int32),
        means2d: wp.array(dtype=wp.vec2),
        conics: wp.array(dtype=wp.vec3),
        colors: wp.array(dtype=wp.vec3),
        opacities: wp.array(dtype=float),
        depths: wp.array(dtype=float),
        width: int,
        height: int,
        tile_size: int,
        tiles_x: int,
        block: int,
        out_t: wp.array(dtype=float),
        out_last: wp.array(dtype=wp.int32),
        v_rgb: wp.array(dtype=wp.vec3),
        v_alpha: wp.array(dtype=float),
        v_depth: wp.array(dtype=float),
        grads: wp.array(dtype=grad_vec),
    ):
        """Gradients of one pixel's premultiplied rgb, alpha = 1 - T (and depth), summed over
        the pixels of a block before one atomic add per Gaussian into ``grads`` [N].

        Launch with ``wp.launch_tiled(dim=[num_pixels_padded // block], block_dim=block)`` where
        ``block`` divides ``tile_size^2``, so that a block is part of one tile (the reduction
        spares the atomics on Gaussians that many pixels share), or is 1 (one pixel per block,
        no reduction: the CPU's choice). All threads of a block walk the tile's list together
        from the block's deepest last index, so every thread reaches each cooperative reduction.
        """
        blk, lane = wp.tid()
        pix = pixel_of(blk * block + lane, tile_size, tiles_x)
        x = pix[0]
        y = pix[1]
        inside = x < width and y < height
        last = int(-1)
        t_final = float(1.0)
        g_rgb = wp.vec3(0.0, 0.0, 0.0)
        g_depth = float(0.0)
        g_alpha = float(0.0)
        if inside:
            p = y * width + x
            last = int(out_last[p])
            t_final = out_t[p]
            g_rgb = v_rgb[p]
            g_alpha = v_alpha[p]
            if wp.static(full):
                g_depth = v_depth[p]
        block_last = wp.tile_max(wp.tile(last))[0]
        start = ranges[pix[2], 0]
        px = float(x) + 0.5
        py = float(y) + 0.5

        t = t_final
        behind_rgb = wp.vec3(0.0, 0.0, 0.0)  # sum over later Gaussians j of w_j c_j
        behind_depth = float(0.0)
        for step in range(block_last - start + 1):
            k = block_last - step
            g = gauss_ids[k]
            d = grad_vec()
            if k <= last:
                cn = conics[g]
                s = gaussian_sigma(means2d[g], cn, px, py)
                gauss = wp.exp(-s[0])
                raw = opacities[g] * gauss
                alpha = wp.min(ALPHA_MAX, raw)
                if s[0] >= 0.0 and alpha >= ALPHA_MIN:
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
            total = wp.tile_sum(wp.tile(d, preserve_type=True))[0]
            if lane == 0 and wp.dot(total, total) > 0.0:  # no atomic for a Gaussian the block missed
                wp.atomic_add(grads, g, total)

    return blend_backward_kernel, grad_vec
