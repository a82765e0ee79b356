"""The sky colour match's per-image terms from its sums, one thread an image, both directions.

Per image b, with the photo's and the neural sky's sums P_c and Q_c (channel c) over its n sky
pixels (``sums`` [B, 2, 3], ``n`` [B]), trust t = n / (n + half), means p_c = P_c / max(n, 1)
and q_c = Q_c / max(n, 1), and the floored log flog(x) = log x from ``floor`` up, its tangent
there below (log floor - (floor - x) / floor):

    gain_c = clamp(1 - t + t P_c / max(Q_c, 1e-6), lo, hi)     (no gradient)
    level  = t mean_c (flog(p_c) - flog(q_c))^2

and the backward gives d level / d Q_c = -(2 t / 3) (flog(p_c) - flog(q_c)) / (max(q_c, floor)
max(n, 1)) times the level's cotangent (flog'(x) = 1 / max(x, floor), the log's at the floor
too), d level / d P_c the same with p_c and the opposite sign, and none for n (a count). Both
written by hand and checked against the float64 torch twin
(``warpsky.ops.sky_match.match_terms_torch``) and finite differences (tests/test_sky_match.py).
"""

from __future__ import annotations

import warp as wp

# both directions are written out: Warp's generated adjoints are neither used nor compiled
wp.set_module_options({"enable_backward": False})


@wp.func
def floored_log(x: float, floor: float) -> float:
    """log x for x >= floor, else the tangent line there."""
    if x >= floor:
        return wp.log(x)
    return wp.log(floor) - (floor - x) / floor


@wp.kernel
def match_forward(sums: wp.array3d(dtype=float), n: wp.array(dtype=float), half: float, lo: float, hi: float,
                  floor: float, gain: wp.array2d(dtype=float), level: wp.array(dtype=float)):
    """``gain`` [B, 3] and ``level`` [B] of image b = thread b (module doc)."""
    b = wp.tid()
    trust = n[b] / (n[b] + half)
    count = wp.max(n[b], 1.0)
    total = float(0.0)
    for c in range(3):
        p = sums[b, 0, c]
        q = sums[b, 1, c]
        gain[b, c] = wp.clamp(1.0 - trust + trust * (p / wp.max(q, 1.0e-6)), lo, hi)
        d = floored_log(p / count, floor) - floored_log(q / count, floor)
        total += d * d
    level[b] = trust * total / 3.0


@wp.kernel
def match_backward(sums: wp.array3d(dtype=float), n: wp.array(dtype=float), half: float, floor: float,
                   v_level: wp.array(dtype=float), v_sums: wp.array3d(dtype=float)):
    """``v_sums`` [B, 2, 3]: the level's cotangent ``v_level`` [B] through the level to the sums
    of image b = thread b (module doc)."""
    b = wp.tid()
    trust = n[b] / (n[b] + half)
    count = wp.max(n[b], 1.0)
    for c in range(3):
        p = sums[b, 0, c] / count
        q = sums[b, 1, c] / count
        v_d = v_level[b] * (2.0 * trust / 3.0) * (floored_log(p, floor) - floored_log(q, floor)) / count
        v_sums[b, 0, c] = v_d / wp.max(p, floor)
        v_sums[b, 1, c] = -v_d / wp.max(q, floor)
