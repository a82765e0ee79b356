"""The footprint of a projected Gaussian: the pixels where the blend can draw it.

The blend skips a pixel where ``o * exp(-q / 2) < 1/255``, q being the Mahalanobis form
``d^T conic d`` of the pixel centre's offset d from the mean, so a Gaussian of opacity o draws
only inside the ellipse ``q <= 2 ln(255 o)``. Binning lists a Gaussian in the tiles whose pixel
centres that ellipse meets, and the blend backward skips, for a whole block, a Gaussian that
misses the block's pixels. The level carries a small margin so that float rounding never drops a
pixel the blend would draw.
"""

import warp as wp

from .projection import ALPHA_MIN

#: relative margin on the footprint's q-level (float32 rounding in the blend's own q).
FOOTPRINT_MARGIN = 1.0e-3


@wp.func
def footprint_level(opacity: float) -> float:
    """q-level of the footprint ellipse ``q <= level`` of a Gaussian of ``opacity`` (with margin)."""
    t = 2.0 * wp.log(opacity / ALPHA_MIN)
    return wp.max(t, 0.0) + FOOTPRINT_MARGIN * (1.0 + t)


@wp.func
def footprint_box(mean: wp.vec2, conic: wp.vec3, level: float, radius: int, tile_size: int, tiles_x: int,
                  tiles_y: int) -> wp.vec4i:
    """Tiles [x0, x1) x [y0, y1) of the footprint ellipse's axis-aligned box (half-extents
    sqrt(level * Sigma_xx), sqrt(level * Sigma_yy) px, at most ``radius``)."""
    det = conic[0] * conic[2] - conic[1] * conic[1]
    r = float(radius)
    ex = wp.min(wp.sqrt(level * conic[2] / det), r)
    ey = wp.min(wp.sqrt(level * conic[0] / det), r)
    ts = float(tile_size)
    x0 = wp.clamp(int(wp.floor((mean[0] - ex) / ts)), 0, tiles_x)
    x1 = wp.clamp(int(wp.floor((mean[0] + ex) / ts)) + 1, 0, tiles_x)
    y0 = wp.clamp(int(wp.floor((mean[1] - ey) / ts)), 0, tiles_y)
    y1 = wp.clamp(int(wp.floor((mean[1] + ey) / ts)) + 1, 0, tiles_y)
    return wp.vec4i(x0, x1, y0, y1)


@wp.func
def edge_min(conic: wp.vec3, d_fixed: float, lo: float, hi: float, fixed_is_x: bool) -> float:
    """Minimum of q over one edge of a rectangle: the offset along one axis is ``d_fixed``,
    the other runs over [lo, hi]."""
    a = conic[0]
    b = conic[1]
    c = conic[2]
    q = float(0.0)
    if fixed_is_x:
        dy = wp.clamp(-b * d_fixed / c, lo, hi)
        q = a * d_fixed * d_fixed + 2.0 * b * d_fixed * dy + c * dy * dy
    else:
        dx = wp.clamp(-b * d_fixed / a, lo, hi)
        q = a * dx * dx + 2.0 * b * dx * d_fixed + c * d_fixed * d_fixed
    return q


@wp.func
def touches_pixels(mean: wp.vec2, conic: wp.vec3, level: float, x0: int, x1: int, y0: int, y1: int) -> bool:
    """True when some point of the rectangle spanned by the centres of pixels [x0, x1) x [y0, y1)
    has q <= ``level`` (the rectangle must hold at least one pixel).

    q is convex, so its minimum over the rectangle is 0 when the mean lies inside, else on one
    of the four edges (each a 1-D quadratic, minimised in closed form and clamped).
    """
    lx = float(x0) + 0.5 - mean[0]
    hx = float(x1) - 0.5 - mean[0]
    ly = float(y0) + 0.5 - mean[1]
    hy = float(y1) - 0.5 - mean[1]
    if lx <= 0.0 and hx >= 0.0 and ly <= 0.0 and hy >= 0.0:
        return True
    q = wp.min(edge_min(conic, lx, ly, hy, True), edge_min(conic, hx, ly, hy, True))
    q = wp.min(q, wp.min(edge_min(conic, ly, lx, hx, False), edge_min(conic, hy, lx, hx, False)))
    return q <= level
