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
    """Blend one pixel; writes premultiplied rgb, depth, final transmittance and the index (in
    the sorted list) of the last Gaussian blended, -1 if none. Outputs are [H*W], row-major."""
    pix = pixel_of(wp.tid(), tile_size, tiles_x)
    x = pix[0]
    y = pix[1]
    if x >= width or y >= height:
        return
    px = float(x) + 0.5
    py = float(y) + 0.5
    start = ranges[pix[2], 0]
    end = ranges[pix[2], 1]

    t = float(1.0)
    rgb = wp.vec3(0.0, 0.0, 0.0)
    depth = float(0.0)
    last = int(-1)
    for k in range(start, end):
        g = gauss_ids[k]
        s = gaussian_sigma(means2d[g], conics[g], px, py)
        if s[0] < 0.0:
            continue
        alpha = wp.min(ALPHA_MAX, opacities[g] * wp.exp(-s[0]))
        if alpha < ALPHA_MIN:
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


@wp.kernel
def blend_backward(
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
    out_t: wp.array(dtype=float),
    out_last: wp.array(dtype=wp.int32),
    v_rgb: wp.array(dtype=wp.vec3),
    v_alpha: wp.array(dtype=float),
    v_depth: wp.array(dtype=float),
    v_means2d: wp.array(dtype=wp.vec2),
    v_means2d_abs: wp.array(dtype=wp.vec2),
    v_conics: wp.array(dtype=wp.vec3),
    v_colors: wp.array(dtype=wp.vec3),
    v_opacities: wp.array(dtype=float),
    v_depths: wp.array(dtype=float),
):
    """Accumulate (atomically) the gradients of one pixel's premultiplied rgb, alpha = 1 - T and
    depth into the per-Gaussian gradients. ``v_means2d_abs`` sums |per-pixel v_means2d|."""
    pix = pixel_of(wp.tid(), tile_size, tiles_x)
    x = pix[0]
    y = pix[1]
    if x >= width or y >= height:
        return
    p = y * width + x
    last = int(out_last[p])
    if last < 0:
        return
    px = float(x) + 0.5
    py = float(y) + 0.5
    start = ranges[pix[2], 0]

    t_final = out_t[p]
    g_rgb = v_rgb[p]
    g_depth = v_depth[p]
    g_alpha = v_alpha[p]
    t = t_final
    behind_rgb = wp.vec3(0.0, 0.0, 0.0)  # sum over later Gaussians j of w_j c_j
    behind_depth = float(0.0)
    for step in range(last - start + 1):
        k = last - step
        g = gauss_ids[k]
        s = gaussian_sigma(means2d[g], conics[g], px, py)
        if s[0] < 0.0:
            continue
        gauss = wp.exp(-s[0])
        raw = opacities[g] * gauss
        alpha = wp.min(ALPHA_MAX, raw)
        if alpha < ALPHA_MIN:
            continue
        one_minus = 1.0 - alpha
        t = t / one_minus  # transmittance in front of Gaussian g
        w = alpha * t
        c = colors[g]
        z = depths[g]

        wp.atomic_add(v_colors, g, w * g_rgb)
        wp.atomic_add(v_depths, g, w * g_depth)
        v_a = (
            wp.dot(g_rgb, t * c - behind_rgb / one_minus)
            + g_depth * (t * z - behind_depth / one_minus)
            + g_alpha * t_final / one_minus
        )
        behind_rgb = behind_rgb + w * c
        behind_depth = behind_depth + w * z

        if raw <= ALPHA_MAX:
            wp.atomic_add(v_opacities, g, gauss * v_a)
            v_sigma = -alpha * v_a
            dx = s[1]
            dy = s[2]
            cn = conics[g]
            wp.atomic_add(v_conics, g, v_sigma * wp.vec3(0.5 * dx * dx, dx * dy, 0.5 * dy * dy))
            v_m = v_sigma * wp.vec2(cn[0] * dx + cn[1] * dy, cn[1] * dx + cn[2] * dy)
            wp.atomic_add(v_means2d, g, v_m)
            wp.atomic_add(v_means2d_abs, g, wp.vec2(wp.abs(v_m[0]), wp.abs(v_m[1])))
