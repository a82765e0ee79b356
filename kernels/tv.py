"""Total variation of a cubemap across its faces and their edges (the sky-aware loss's TV
term), and its adjoint, read straight from the cubemap.

A ring is one padded face [L+2, L+2]: a face's L x L texels inside a one-texel border taken
from the adjacent faces (``warpsky.ops.cubemap.padded_rings``). The kernels never build the
rings: ring ``m`` = (image, channel, face) reads its texel (a, b) from the cubemap through
``source`` [6 (L+2)^2], the flat index f' L^2 + i L + j of the face texel that each padded
position of each face copies (``warpsky.ops.cubemap.border_source``). The TV pairs of ring
``p`` are the horizontal ones ``(p[r, s], p[r, s+1])`` of the face's rows (r in 1..L, s in
0..L) and the vertical ones ``(p[r, s], p[r+1, s])`` of its columns (r in 0..L, s in 1..L):
every pair inside the face and every pair across its four edges, none along the border itself.

The forward writes one partial sum of squared differences a ring row (no atomics, accumulated
in float64); the backward is one thread a ring texel, reading its up to four pairs, which adds
its gradient to the face texel it copies (atomically: a texel is copied by its own ring and by
the borders of its neighbours'). Straight from the definition, so both are checked against a
float64 torch twin on the rings (warpsky.ops.tv).
"""

import warp as wp

# both directions are written out: Warp's generated adjoints are neither used nor compiled
wp.set_module_options({"enable_backward": False})


@wp.func
def ring_source(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), m: int, a: int, b: int) -> wp.vec4i:
    """(face row of ``cube`` [B 6, C, L, L], channel, row, column) that ring ``m`` = (image B,
    channel, face) copies at its padded position (a, b)."""
    C = cube.shape[1]
    L = cube.shape[2]
    n = L + 2
    f = m % 6
    s = source[(f * n + a) * n + b]
    return wp.vec4i((m / (6 * C)) * 6 + s / (L * L), (m / 6) % C, (s / L) % L, s % L)


@wp.func
def ring_texel(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), m: int, a: int, b: int) -> float:
    """Texel (a, b) of ring ``m`` (:func:`ring_source`)."""
    t = ring_source(cube, source, m, a, b)
    return cube[t[0], t[1], t[2], t[3]]


@wp.kernel
def cube_tv_rows(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), scale: wp.float64,
                 partial: wp.array2d(dtype=float)):
    """``partial[m, r]`` [M, L+1] = ``scale`` times the squared differences of ring m's pairs
    that start on row r: the horizontal ones of that row (r >= 1) and the vertical ones down to
    row r + 1. Launch over (M = B 6 C, L + 1)."""
    m, r = wp.tid()
    n = cube.shape[2] + 2
    total = wp.float64(0.0)
    for s in range(n - 1):
        p = ring_texel(cube, source, m, r, s)
        if r >= 1:
            h = ring_texel(cube, source, m, r, s + 1) - p
            total += wp.float64(h * h)
        if s >= 1:
            v = ring_texel(cube, source, m, r + 1, s) - p
            total += wp.float64(v * v)
    partial[m, r] = float(total * scale)


@wp.kernel
def cube_tv_backward(cube: wp.array4d(dtype=float), source: wp.array(dtype=int), scale: float,
                     upstream: wp.array(dtype=float), grad: wp.array4d(dtype=float)):
    """Adds to ``grad`` [B 6, C, L, L] (zeros before) ``scale upstream[0]`` times d (sum of the
    squared differences of every TV pair) / d cube, one ring texel (m, a, b) a thread. Launch
    over (M = B 6 C, L + 2, L + 2)."""
    m, a, b = wp.tid()
    L = cube.shape[2]
    p = ring_texel(cube, source, m, a, b)
    g = float(0.0)
    if a >= 1 and a <= L:  # on a face row: the horizontal pairs to the left and to the right
        if b >= 1:
            g += p - ring_texel(cube, source, m, a, b - 1)
        if b <= L:
            g -= ring_texel(cube, source, m, a, b + 1) - p
    if b >= 1 and b <= L:  # on a face column: the vertical pairs above and below
        if a >= 1:
            g += p - ring_texel(cube, source, m, a - 1, b)
        if a <= L:
            g -= ring_texel(cube, source, m, a + 1, b) - p
    if g != 0.0:
        t = ring_source(cube, source, m, a, b)
        wp.atomic_add(grad, t[0], t[1], t[2], t[3], 2.0 * g * scale * upstream[0])
