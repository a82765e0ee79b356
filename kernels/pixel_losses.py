"""The per-pixel loss terms of the sky-aware method in one pass each way (Warp only).

Pixels are flat: images [N] of ``wp.vec3`` (the rasteriser's [..., H, W, 3] flattened, linear
RGB), the accumulated opacity O and the masks [N] of float (weights in [0, 1]). With the
transient mask ``tr`` and the sky mask ``s`` of a pixel, the masks the terms read are

    keep   = 1 - tr              (or 1 where the photometric terms supervise every pixel)
    static = (1 - tr) (1 - s)    (neither transient nor sky, whatever keep is)

and the forward sums, over the pixels, the numerators and denominators of three masked means:

    L1       keep |pred - target| (its three channels)     over 3 keep
    sky      s (-log((1 - O) + eps O))                       over s
    static   static (-log(eps + (1 - eps) O))                over static

It also writes ``filled`` = keep pred + (1 - keep) target (the image the SSIM windows read, so
that transient pixels add no error there) and ``keep`` itself. Thread t of T handles the pixels
t, t + T, t + 2 T, ... (neighbouring threads read neighbouring pixels) and writes its six sums,
accumulated in float64, as row t of ``partials`` [T, 6] (the numerators L1, sky, static, then
the denominators 3 keep, s, static; each pixel's terms in float32, as torch computed them
before); the caller adds the rows. The backward
takes the cotangents of ``filled`` and of the three means and is elementwise. Both are
written by hand (the forward's loop carries its sums), and checked against a float64 torch twin
and finite differences (tests/test_pixel_losses.py).
"""

from __future__ import annotations

import warp as wp

# both directions are written out: Warp's generated adjoints are neither used nor compiled
wp.set_module_options({"enable_backward": False})

@wp.func
def sgn(x: float) -> float:
    """torch.sgn: -1, 0 or 1 (the subgradient torch's abs gives at 0 is 0)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@wp.func
def keep_weight(transient: wp.array(dtype=float), p: int, mask_transient: int) -> float:
    """keep of pixel ``p``: 1 - transient, or 1 when the photometric terms skip no pixel."""
    if mask_transient != 0:
        return 1.0 - transient[p]
    return 1.0


@wp.kernel
def pixel_losses_forward(pred: wp.array(dtype=wp.vec3), target: wp.array(dtype=wp.vec3), alpha: wp.array(dtype=float),
                         transient: wp.array(dtype=float), sky: wp.array(dtype=float), eps: float,
                         mask_transient: int, sky_terms: int, static_term: int,
                         filled: wp.array(dtype=wp.vec3), keep: wp.array(dtype=float),
                         partials: wp.array2d(dtype=wp.float64)):
    """``filled``, ``keep`` [N] and row t of ``partials`` [T, 6] (module doc). ``sky_terms`` 0:
    no opacity terms (``alpha`` and ``sky`` are not read); ``static_term`` 0: no static one;
    ``mask_transient`` 0: keep = 1 (``transient`` is read only by the static term)."""
    t = wp.tid()
    threads = partials.shape[0]
    l1 = wp.float64(0.0)
    keep_count = wp.float64(0.0)
    sky_sum = wp.float64(0.0)
    sky_count = wp.float64(0.0)
    static_sum = wp.float64(0.0)
    static_count = wp.float64(0.0)
    for p in range(t, pred.shape[0], threads):
        x = pred[p]
        y = target[p]
        k = keep_weight(transient, p, mask_transient)
        filled[p] = k * x + (1.0 - k) * y
        keep[p] = k
        d = x - y
        l1 += wp.float64(k) * (wp.float64(wp.abs(d[0])) + wp.float64(wp.abs(d[1])) + wp.float64(wp.abs(d[2])))
        keep_count += wp.float64(k)
        if sky_terms != 0:
            o = alpha[p]
            s = sky[p]
            sky_sum += wp.float64(s * -wp.log((1.0 - o) + eps * o))  # exact at O = 0 and O = 1
            sky_count += wp.float64(s)
            if static_term != 0:
                st = (1.0 - transient[p]) * (1.0 - s)
                static_sum += wp.float64(st * -wp.log(eps + (1.0 - eps) * o))
                static_count += wp.float64(st)
    partials[t, 0] = l1
    partials[t, 1] = sky_sum
    partials[t, 2] = static_sum
    partials[t, 3] = wp.float64(3.0) * keep_count
    partials[t, 4] = sky_count
    partials[t, 5] = static_count


@wp.kernel
def pixel_losses_backward(pred: wp.array(dtype=wp.vec3), target: wp.array(dtype=wp.vec3), alpha: wp.array(dtype=float),
                          transient: wp.array(dtype=float), sky: wp.array(dtype=float), eps: float,
                          mask_transient: int, sky_terms: int, static_term: int,
                          v_filled: wp.array(dtype=wp.vec3), v_l1: wp.array(dtype=float),
                          v_sky: wp.array(dtype=float), v_static: wp.array(dtype=float),
                          weights: wp.array(dtype=float), v_pred: wp.array(dtype=wp.vec3),
                          v_alpha: wp.array(dtype=float)):
    """dL/dpred [N] and, with ``sky_terms``, dL/dO [N] (else ``v_alpha`` is not written), one
    pixel a thread, from the cotangents of ``filled`` [N] and of the three means (arrays of
    one), whose denominators are ``weights`` [3] (3 sum keep, sum s, sum static, floored):

        dL/dpred = keep (v_filled + v_L1 / w_L1 sgn(pred - target))
        dL/dO    = v_sky / w_sky s (1 - eps) / ((1 - O) + eps O)
                   - v_static / w_static static (1 - eps) / (eps + (1 - eps) O)
    """
    p = wp.tid()
    k = keep_weight(transient, p, mask_transient)
    d = pred[p] - target[p]
    g = v_l1[0] / weights[0]
    v_pred[p] = k * (v_filled[p] + g * wp.vec3(sgn(d[0]), sgn(d[1]), sgn(d[2])))
    if sky_terms != 0:
        one = wp.float64(1.0)
        e = wp.float64(eps)
        o = wp.float64(alpha[p])
        s = sky[p]
        v = wp.float64(v_sky[0] / weights[1] * s) * (one - e) / ((one - o) + e * o)
        if static_term != 0:
            st = (1.0 - transient[p]) * (1.0 - s)
            v -= wp.float64(v_static[0] / weights[2] * st) * (one - e) / (e + (one - e) * o)
        v_alpha[p] = float(v)
