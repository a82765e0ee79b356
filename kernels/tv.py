"""Total variation of a cubemap across its faces and their edges (the sky-aware loss's TV
term), and its adjoint, read straight from the cubemap.

A ring is one padded face [L+2, L+2]: a face's L x L texels inside a one-texel border taken
from the adjacent faces (``warpsky.ops.cubemap.padded_rings``). The kernels never build the
rings: ring ``m`` = (image, channel, face) reads its texel (a, b) from the cubemap, the face's
own texel (a - 1, b - 1) inside and on the border through ``source`` [6 (L+2)^2], the flat index
f' L^2 + i L + j of the face texel that each padded position of each face copies
(``warpsky.ops.cubemap.border_source``). The TV pairs of ring
``p`` are the horizontal ones ``(p[r, s], p[r, s+1])`` of the face's rows (r in 1..L, s in
0..L) and the vertical ones ``(p[r, s], p[r+1, s])`` of its columns (r in 0..L, s in 1..L):
every pair inside the face and every pair across its four edges, none along the border itself.

A thread of either kernel takes a run of ``span`` columns of one row of one ring: the whole row on
the CPU, whose single-threaded kernels pay per thread (a thread a texel cost it several times
more), one column on CUDA, where a thread a row left the card nearly idle (about 12,300 threads
for the default sky: 0.27 ms forward and 0.55 ms backward a step on an H200, 2026-12-25). The
forward writes one partial sum of squared differences a run (no atomics, accumulated in float64);
the backward gathers for each texel of its run the derivative at each ring position that copies it
(its own, and the borders of its neighbours' rings: an inverse of the border-source table), each
over its up to four pairs; no atomics, so the same bits on every device and for every span.
Straight from the definition, so both are checked against a float64 torch twin on the rings
(warpsky.ops.tv).
"""

import warp as wp

# both directions are written out: Warp's generated adjoints are neither used nor compiled
wp.set_module_options({"enable_backward": False})


@wp.func
def ring_texel(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), base: int, f: int, c: int, a: int,
               b: int) -> float:
    """Channel ``c`` of texel (a, b) of the ring of face ``f`` of image ``base`` / 6 in ``cube``
    [B 6, C, L, L]: the face's own texel (a - 1, b - 1) inside, the border-source table's on
    the border. (Indices computed in place: returning them as a vector made the kernels several
    times slower on the CPU.)"""
    L = cube.shape[2]
    if a >= 1 and a <= L and b >= 1 and b <= L:
        return cube[base + f, c, a - 1, b - 1]
    n = L + 2
    s = source[(f * n + a) * n + b]
    return cube[base + s / (L * L), c, (s / L) % L, s % L]


@wp.kernel
def cube_tv_rows(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), scale: wp.float64, span: int,
                 partial: wp.array3d(dtype=float)):
    """``partial[m, r, run]`` [M, L+1, R] = ``scale`` times the squared differences of ring m's
    pairs that start on row r in columns run span .. (run+1) span - 1 (those below L+1): the
    horizontal ones of that row (r >= 1) and the vertical ones down to row r + 1. Launch over
    (M = B 6 C, L + 1, R = ceil((L+1) / span))."""
    m, r, run = wp.tid()
    n = cube.shape[2] + 2
    C = cube.shape[1]
    base = (m / (6 * C)) * 6  # ring m = (image, channel, face)
    f = m % 6
    c = (m / 6) % C
    total = wp.float64(0.0)
    for s in range(run * span, wp.min((run + 1) * span, n - 1)):
        p = ring_texel(cube, source, base, f, c, r, s)
        if r >= 1:
            h = ring_texel(cube, source, base, f, c, r, s + 1) - p
            total += wp.float64(h * h)
        if s >= 1:
            v = ring_texel(cube, source, base, f, c, r + 1, s) - p
            total += wp.float64(v * v)
    partial[m, r, run] = float(total * scale)


@wp.func
def ring_grad(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), base: int, f: int, c: int, a: int,
              b: int) -> float:
    """Half the derivative of the sum of the squared differences of the TV pairs of that ring
    (:func:`ring_texel`) w.r.t. its texel (a, b): over its up to four pairs."""
    L = cube.shape[2]
    p = ring_texel(cube, source, base, f, c, a, b)
    g = float(0.0)
    if a >= 1 and a <= L:  # on a face row: the horizontal pairs to the left and to the right
        if b >= 1:
            g += p - ring_texel(cube, source, base, f, c, a, b - 1)
        if b <= L:
            g -= ring_texel(cube, source, base, f, c, a, b + 1) - p
    if b >= 1 and b <= L:  # on a face column: the vertical pairs above and below
        if a >= 1:
            g += p - ring_texel(cube, source, base, f, c, a - 1, b)
        if a <= L:
            g -= ring_texel(cube, source, base, f, c, a + 1, b) - p
    return g


@wp.kernel
def cube_tv_backward(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), copies: wp.array2d(dtype=int),
                     scale: float, span: int, upstream: wp.array(dtype=float), grad: wp.array4d(dtype=float)):
    """``grad`` [B 6, C, L, L] = ``scale upstream[0]`` times d (sum of the squared differences
    of every TV pair) / d cube, texel (i, j) of ring m from the texel's own position in
    its face's ring, plus the border positions of the neighbouring faces' rings that copy it,
    ``copies`` [6 L^2, K] (flat padded positions f' (L+2)^2 + a (L+2) + b, -1 past the last; at
    most 2 a texel for L > 1, 4 for L = 1). No atomics: each texel is written once. Launch
    over (M = B 6 C, L, R = ceil(L / span)): thread (m, i, run) takes columns run span ..
    (run+1) span - 1 (those below L) of face row i."""
    m, i, run = wp.tid()
    L = cube.shape[2]
    C = cube.shape[1]
    n = L + 2
    base = (m / (6 * C)) * 6  # ring m = (image, channel, face)
    f = m % 6
    c = (m / 6) % C
    factor = 2.0 * scale * upstream[0]
    for j in range(run * span, wp.min((run + 1) * span, L)):
        g = ring_grad(cube, source, base, f, c, i + 1, j + 1)
        t = (f * L + i) * L + j
        for k in range(copies.shape[1]):
            q = copies[t, k]
            if q >= 0:
                g += ring_grad(cube, source, base, q / (n * n), c, (q / n) % n, q % n)
        grad[base + f, c, i, j] = g * factor
