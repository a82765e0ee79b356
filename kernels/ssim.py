"""SSIM map of two images and its gradient w.r.t. the first, in one pass each (Warp only).

Images are [H, W, C] float32 (the rasteriser's layout), one thread per (pixel, channel). The
window is a separable, normalised Gaussian of ``2 R + 1`` taps ``g`` (given by the caller), over
the images padded by reflection without repeating the edge (kornia's "reflect": index -1 reads 1, index n
reads n - 2; folded again where the window is wider than the image). With the local
moments m1 = E[x], m2 = E[y], e11 = E[x^2], e22 = E[y^2], e12 = E[xy] of each window:

    S = (2 m1 m2 + C1)(2 (e12 - m1 m2) + C2) / ((m1^2 + m2^2 + C1)((e11 - m1^2) + (e22 - m2^2) + C2))

The forward also writes the partial derivatives of S w.r.t. m1, e11 and e12 (the only moments
that depend on x). The backward gathers, for each pixel p of x, over the windows q that read
it: dL/dx(p) = sum_q w(q, p) v(q) (dS/dm1(q) + 2 x(p) dS/de11(q) + y(p) dS/de12(q)), v the
cotangent of the map, with w(q, p) the window weight of every padded position of q's window
that reflects onto p: per axis g(p - q), plus g(-p - q) for p's mirror image before the first
row or column and g(2 (n - 1) - p - q) for the one after the last, where the tap exists (every
tap tested along an axis no longer than R). All such windows q lie within R of p. The
kernels have loops and are differentiated by hand (tests: float64 autograd twin, finite
differences, kornia's map). Both accumulate in float64 (the moments' differences cancel, and a
gradient is a sum of 121 terms): float32 in and out, well within float32 rounding of the
float64 result.
"""

from __future__ import annotations

import warp as wp


@wp.func
def reflect(u: int, n: int) -> int:
    """Index ``u`` reflected into [0, n) without repeating the edge, folding as often as it
    takes (images narrower than the window; kornia does the same)."""
    if u >= 0 and u < n:
        return u
    if n == 1:
        return 0
    period = 2 * (n - 1)
    u = ((u % period) + period) % period
    if u >= n:
        return period - u
    return u


@wp.func
def tap(g: wp.array(dtype=float), t: int, radius: int) -> float:
    """Weight of tap ``t`` (in [-radius, radius]; 0 outside) of the 1-D window ``g``."""
    if t < -radius or t > radius:
        return 0.0
    return g[t + radius]


@wp.func
def adjoint_weight(g: wp.array(dtype=float), p: int, q: int, n: int, radius: int) -> float:
    """Sum of the window weights, along one axis of length ``n``, with which the window centred
    at ``q`` reads index ``p`` through the reflected padding (module doc). An axis longer than
    the radius reflects each side once: p itself and its two mirror images; a shorter one folds
    more often, and every tap is tested."""
    if n <= radius:
        w = float(0.0)
        for t in range(-radius, radius + 1):
            if reflect(q + t, n) == p:
                w += g[t + radius]
        return w
    w = tap(g, p - q, radius)
    if p >= 1:
        w += tap(g, -p - q, radius)
    if p <= n - 2:
        w += tap(g, 2 * (n - 1) - p - q, radius)
    return w


@wp.kernel
def ssim_forward(x: wp.array3d(dtype=float), y: wp.array3d(dtype=float), g: wp.array(dtype=float), radius: int,
                 c1: float, c2: float, with_partials: int, ssim: wp.array3d(dtype=float),
                 d_m1: wp.array3d(dtype=float), d_e11: wp.array3d(dtype=float), d_e12: wp.array3d(dtype=float)):
    """SSIM map [H, W, C] of x and y; with ``with_partials`` also dS/dm1, dS/de11, dS/de12."""
    i, j, c = wp.tid()
    h = x.shape[0]
    w = x.shape[1]
    m1 = wp.float64(0.0)
    m2 = wp.float64(0.0)
    e11 = wp.float64(0.0)
    e22 = wp.float64(0.0)
    e12 = wp.float64(0.0)
    for a in range(-radius, radius + 1):
        r = reflect(i + a, h)
        ga = g[a + radius]
        for b in range(-radius, radius + 1):
            k = reflect(j + b, w)
            wt = wp.float64(ga * g[b + radius])
            xv = wp.float64(x[r, k, c])
            yv = wp.float64(y[r, k, c])
            m1 += wt * xv
            m2 += wt * yv
            e11 += wt * xv * xv
            e22 += wt * yv * yv
            e12 += wt * xv * yv
    two = wp.float64(2.0)
    a1 = two * m1 * m2 + wp.float64(c1)
    a2 = two * (e12 - m1 * m2) + wp.float64(c2)
    b1 = m1 * m1 + m2 * m2 + wp.float64(c1)
    b2 = (e11 - m1 * m1) + (e22 - m2 * m2) + wp.float64(c2)
    den = b1 * b2
    s = a1 * a2 / den
    ssim[i, j, c] = float(s)
    if with_partials != 0:
        d_m1[i, j, c] = float(two * m2 * (a2 - a1) / den - s * two * m1 * (b2 - b1) / den)
        d_e11[i, j, c] = float(-s / b2)
        d_e12[i, j, c] = float(two * a1 / den)


@wp.kernel
def ssim_backward(x: wp.array3d(dtype=float), y: wp.array3d(dtype=float), g: wp.array(dtype=float), radius: int,
                  v_ssim: wp.array3d(dtype=float), d_m1: wp.array3d(dtype=float), d_e11: wp.array3d(dtype=float),
                  d_e12: wp.array3d(dtype=float), v_x: wp.array3d(dtype=float)):
    """dL/dx [H, W, C] from the cotangent ``v_ssim`` of the map and the forward's partials."""
    i, j, c = wp.tid()
    h = x.shape[0]
    w = x.shape[1]
    p_sum = wp.float64(0.0)
    q_sum = wp.float64(0.0)
    t_sum = wp.float64(0.0)
    for qi in range(wp.max(i - radius, 0), wp.min(i + radius, h - 1) + 1):
        wi = adjoint_weight(g, i, qi, h, radius)
        for qj in range(wp.max(j - radius, 0), wp.min(j + radius, w - 1) + 1):
            wt = wp.float64(wi * adjoint_weight(g, j, qj, w, radius) * v_ssim[qi, qj, c])
            p_sum += wt * wp.float64(d_m1[qi, qj, c])
            q_sum += wt * wp.float64(d_e11[qi, qj, c])
            t_sum += wt * wp.float64(d_e12[qi, qj, c])
    v_x[i, j, c] = float(p_sum + wp.float64(2.0) * wp.float64(x[i, j, c]) * q_sum + wp.float64(y[i, j, c]) * t_sum)
