"""Seamless bilinear cubemap lookup (Warp only).

Face order and orientation follow the OpenGL cube-map specification (docs/cubemap.md):
faces ``+X, -X, +Y, -Y, +Z, -Z`` = indices 0..5. Each face has an orthonormal basis
``(S, T, M)`` stored as the rows of :func:`face_basis`: ``M`` is the face's outward axis and a
point ``(sc, tc)`` in [-1, 1]^2 on the face is the direction ``M + sc * S + tc * T``. Texel
``(row i, column j)`` of a face with side ``L`` has its centre at
``sc = 2 (j + 0.5) / L - 1`` and ``tc = 2 (i + 0.5) / L - 1``.

Filtering is bilinear between texel centres. A tap that falls one texel outside a face is
replaced by the texel of the adjacent face that touches the same edge point, and a tap beyond a
corner (where only three faces meet) by the mean of the three texels at that corner; the lookup
is therefore continuous over the whole sphere of directions.

The kernel is straight-line (no loops), so its generated adjoint is used for the backward pass
(gradients w.r.t. the cubemap and the directions); the tests check it against a float64 torch
twin and finite differences.
"""

from __future__ import annotations

import warp as wp


@wp.func
def face_basis(f: int) -> wp.mat33:
    """Rows S, T, M of face ``f`` (OpenGL cube-map spec): direction = M + sc S + tc T."""
    if f == 0:  # +X: sc = -z, tc = -y
        return wp.mat33(0.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0)
    if f == 1:  # -X: sc = +z, tc = -y
        return wp.mat33(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 0.0)
    if f == 2:  # +Y: sc = +x, tc = +z
        return wp.mat33(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0)
    if f == 3:  # -Y: sc = +x, tc = -z
        return wp.mat33(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, 0.0)
    if f == 4:  # +Z: sc = +x, tc = -y
        return wp.mat33(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0)
    # -Z: sc = -x, tc = -y
    return wp.mat33(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)


@wp.func
def face_of(d: wp.vec3) -> int:
    """Face whose axis is the major axis of ``d`` (ties go to x, then y)."""
    ax = wp.abs(d[0])
    ay = wp.abs(d[1])
    az = wp.abs(d[2])
    f = int(0)
    if ax >= ay and ax >= az:
        f = wp.where(d[0] >= 0.0, 0, 1)
    elif ay >= az:
        f = wp.where(d[1] >= 0.0, 2, 3)
    else:
        f = wp.where(d[2] >= 0.0, 4, 5)
    return f


@wp.func
def face_coords(f: int, d: wp.vec3) -> wp.vec2:
    """(sc, tc) of direction ``d`` projected onto the plane of face ``f``."""
    b = face_basis(f)
    m = wp.dot(b[2], d)
    return wp.vec2(wp.dot(b[0], d) / m, wp.dot(b[1], d) / m)


@wp.func
def face_point(f: int, sc: float, tc: float) -> wp.vec3:
    """The point (sc, tc) on the plane of face ``f`` as a direction."""
    b = face_basis(f)
    return b[2] + sc * b[0] + tc * b[1]


@wp.func
def texel_index(s: float, L: int) -> int:
    """Index of the texel that contains face coordinate ``s`` in [-1, 1]."""
    return wp.clamp(int(wp.floor((s + 1.0) * 0.5 * float(L))), 0, L - 1)


@wp.func
def neighbour_texel(f: int, sc: float, tc: float, sc_out: float, tc_out: float, L: int) -> wp.vec3i:
    """(face, row, column) of the texel of the face adjacent to face ``f`` that touches the
    edge point (sc, tc) of ``f``; (sc_out, tc_out) lies beyond that edge on ``f``'s plane and
    picks the adjacent face."""
    g = face_of(face_point(f, sc_out, tc_out))
    uv = face_coords(g, face_point(f, sc, tc))
    return wp.vec3i(g, texel_index(uv[1], L), texel_index(uv[0], L))


@wp.func
def texel(cube: wp.array4d(dtype=float), f: int, c: int, i: int, j: int) -> float:
    """Channel ``c`` of texel (row i, column j) of face ``f``, where i and j may lie one texel
    outside the face: such taps read the adjacent face, corner taps the mean of three texels."""
    L = cube.shape[2]
    ci = wp.clamp(i, 0, L - 1)
    cj = wp.clamp(j, 0, L - 1)
    out_i = i != ci
    out_j = j != cj
    side_i = wp.where(i < 0, -1.0, 1.0)
    side_j = wp.where(j < 0, -1.0, 1.0)
    sc = 2.0 * (float(cj) + 0.5) / float(L) - 1.0
    tc = 2.0 * (float(ci) + 0.5) / float(L) - 1.0
    own = wp.vec3i(f, ci, cj)
    across_j = own
    across_i = own
    if out_j:
        across_j = neighbour_texel(f, side_j, tc, 2.0 * side_j, tc, L)
    if out_i:
        across_i = neighbour_texel(f, sc, side_i, sc, 2.0 * side_i, L)
    w_own = 1.0
    w_j = 0.0
    w_i = 0.0
    if out_i and out_j:
        w_own = 1.0 / 3.0
        w_j = 1.0 / 3.0
        w_i = 1.0 / 3.0
    elif out_j:
        w_own = 0.0
        w_j = 1.0
    elif out_i:
        w_own = 0.0
        w_i = 1.0
    return (
        w_own * cube[own[0], c, own[1], own[2]]
        + w_j * cube[across_j[0], c, across_j[1], across_j[2]]
        + w_i * cube[across_i[0], c, across_i[1], across_i[2]]
    )


@wp.kernel
def cubemap_lookup_kernel(
    directions: wp.array(dtype=wp.vec3),
    cube: wp.array4d(dtype=float),
    out: wp.array2d(dtype=float),
):
    """out[p, c] = bilinear lookup of channel c of ``cube`` [6, C, L, L] along directions[p].

    Launch with dim = (P, C). Directions need not be unit length but must be non-zero.
    """
    p, c = wp.tid()
    d = directions[p]
    f = face_of(d)
    uv = face_coords(f, d)
    L = float(cube.shape[2])
    x = (uv[0] + 1.0) * 0.5 * L - 0.5  # continuous column, texel centres at integers
    y = (uv[1] + 1.0) * 0.5 * L - 0.5  # continuous row
    x0 = wp.floor(x)
    y0 = wp.floor(y)
    fx = x - x0
    fy = y - y0
    j0 = int(x0)
    i0 = int(y0)
    top = (1.0 - fx) * texel(cube, f, c, i0, j0) + fx * texel(cube, f, c, i0, j0 + 1)
    bottom = (1.0 - fx) * texel(cube, f, c, i0 + 1, j0) + fx * texel(cube, f, c, i0 + 1, j0 + 1)
    out[p, c] = (1.0 - fy) * top + fy * bottom
