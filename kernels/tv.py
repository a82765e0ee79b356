"""Total variation of padded cubemap faces (the sky-aware loss's TV term), and its adjoint.

A ring is one padded face [L+2, L+2] (``warpsky.ops.cubemap.padded_rings``: a face's L x L
texels inside a one-texel border taken from the adjacent faces). The TV pairs of ring ``p`` are
the horizontal ones ``(p[r, s], p[r, s+1])`` of the face's rows (r in 1..L, s in 0..L) and the
vertical ones ``(p[r, s], p[r+1, s])`` of its columns (r in 0..L, s in 1..L): every pair inside
the face and every pair across its four edges, none along the border itself.

The forward writes one partial sum of squared differences a row (no atomics, accumulated in
float64); the backward is one thread a texel, reading its up to four pairs. Straight from the
definition, so both are checked against a float64 torch twin (warpsky.ops.tv).
"""

import warp as wp


@wp.kernel
def ring_tv_rows(rings: wp.array3d(dtype=float), partial: wp.array2d(dtype=float)):
    """``partial[m, r]`` [M, L+1] = the squared differences of ring m's pairs that start on row
    r: the horizontal ones of that row (r >= 1) and the vertical ones down to row r + 1. Launch
    over (M, L + 1)."""
    m, r = wp.tid()
    n = rings.shape[2]  # L + 2
    total = wp.float64(0.0)
    for s in range(n - 1):
        if r >= 1:
            h = rings[m, r, s + 1] - rings[m, r, s]
            total += wp.float64(h * h)
        if s >= 1:
            v = rings[m, r + 1, s] - rings[m, r, s]
            total += wp.float64(v * v)
    partial[m, r] = float(total)


@wp.kernel
def ring_tv_backward(rings: wp.array3d(dtype=float), upstream: wp.array(dtype=float),
                     grad: wp.array3d(dtype=float)):
    """``grad`` [M, L+2, L+2] = ``upstream[0]`` times d (sum of the squared differences of every
    TV pair) / d rings. Launch over (M, L + 2, L + 2)."""
    m, a, b = wp.tid()
    L = rings.shape[1] - 2
    p = rings[m, a, b]
    g = float(0.0)
    if a >= 1 and a <= L:  # on a face row: the horizontal pairs to the left and to the right
        if b >= 1:
            g += p - rings[m, a, b - 1]
        if b <= L:
            g -= rings[m, a, b + 1] - p
    if b >= 1 and b <= L:  # on a face column: the vertical pairs above and below
        if a >= 1:
            g += p - rings[m, a - 1, b]
        if a <= L:
            g -= rings[m, a + 1, b] - p
    grad[m, a, b] = 2.0 * g * upstream[0]
