"""A brute-force, pure-torch twin of :func:`warpsky.rasterize`, for checking the Warp kernels.

Every pixel meets every Gaussian (no tiles, no radii), in whatever dtype the inputs have
(float64 in the tests), with the same conventions and thresholds as the kernels: EWA projection
with the 1.3x field-of-view clamp of the Jacobian, ``eps2d`` low-pass, near/far culling,
``alpha = min(0.999, o exp(-sigma))``, skip ``alpha < 1/255`` or ``sigma < 0``, stop before
``T <= 1e-4``, SH colour ``max(eval + 0.5, 0)``. Memory is O(pixels x Gaussians) per chunk of
pixels, so use it on small images. :func:`sh_colors` is per Gaussian (no pixels) and also
serves training: the colours seen from a corrected camera (:mod:`warpsky.camera_pose`).
"""

from __future__ import annotations

import torch

from warpsky.kernels.blend import ALPHA_MAX, T_MIN
from warpsky.kernels.projection import ALPHA_MIN
from warpsky.kernels import sh as _sh


def quat_to_rotation(quats: torch.Tensor) -> torch.Tensor:
    """[N,4] (w,x,y,z) quaternions, normalised here -> [N,3,3] rotation matrices."""
    w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(-1, 3, 3)


def project(means, quats, scales, viewmat, K, width, height, near_plane=0.01, far_plane=1e10, eps2d=0.3):
    """Returns means2d [N,2], conics [N,3] (a,b,c), depths [N] and valid [N] bool (inside
    near/far with a positive-definite 2D covariance)."""
    rot, t = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ rot.T + t
    z = p[:, 2]
    m = quat_to_rotation(quats) * scales[:, None, :]
    cov_c = rot @ (m @ m.transpose(1, 2)) @ rot.T
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    tx = z * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, p[:, 0] / z))
    ty = z * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, p[:, 1] / z))
    zero = torch.zeros_like(z)
    j = torch.stack([
        torch.stack([fx / z, zero, -fx * tx / z**2], -1),
        torch.stack([zero, fy / z, -fy * ty / z**2], -1),
    ], 1)  # [N,2,3]
    cov2d = j @ cov_c @ j.transpose(1, 2)
    a = cov2d[:, 0, 0] + eps2d
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + eps2d
    det = a * c - b * b
    valid = (z >= near_plane) & (z <= far_plane) & (det > 0)
    safe_det = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c / safe_det, -b / safe_det, a / safe_det], -1)
    means2d = torch.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)
    return means2d, conics, z, valid


def sh_colors(means, coeffs, viewmat, degree):
    """RGB [N,3] from SH ``coeffs`` [N,K,3] of ``degree`` along camera-centre-to-mean directions."""
    rot, t = viewmat[:3, :3], viewmat[:3, 3]
    d = means + rot.T @ t  # means - campos, with campos = -R^T t
    x, y, z = (d / d.norm(dim=-1, keepdim=True)).unbind(-1)
    basis = [torch.full_like(x, _sh.SH_C0)]
    if degree > 0:
        basis += [-_sh.SH_C1 * y, _sh.SH_C1 * z, -_sh.SH_C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        basis += [_sh.SH_C2_0 * x * y, _sh.SH_C2_1 * y * z, _sh.SH_C2_2 * (2 * zz - xx - yy), _sh.SH_C2_3 * x * z,
                  _sh.SH_C2_4 * (xx - yy)]
    if degree > 2:
        basis += [_sh.SH_C3_0 * y * (3 * xx - yy), _sh.SH_C3_1 * x * y * z, _sh.SH_C3_2 * y * (4 * zz - xx - yy),
                  _sh.SH_C3_3 * z * (2 * zz - 3 * xx - 3 * yy), _sh.SH_C3_4 * x * (4 * zz - xx - yy),
                  _sh.SH_C3_5 * z * (xx - yy), _sh.SH_C3_6 * x * (xx - 3 * yy)]
    basis = torch.stack(basis, -1)  # [N, (d+1)^2]
    rgb = (basis[:, :, None] * coeffs[:, : basis.shape[1]]).sum(1)
    return torch.clamp_min(rgb + 0.5, 0.0)


def blend(means2d, conics, colors, opacities, depths, valid, width, height, chunk=4096):
    """Front-to-back blending of every pixel with every valid Gaussian.

    Returns premultiplied rgb [H,W,3], alpha [H,W,1] and depth [H,W,1] (sum of w_i z_i)."""
    order = torch.argsort(torch.where(valid, depths, torch.full_like(depths, float("inf"))), stable=True)
    order = order[: int(valid.sum())]
    m, cn, col, op, z = means2d[order], conics[order], colors[order], opacities[order], depths[order]
    ys, xs = torch.meshgrid(torch.arange(height, dtype=m.dtype, device=m.device) + 0.5,
                            torch.arange(width, dtype=m.dtype, device=m.device) + 0.5, indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)
    outs = []
    for start in range(0, pix.shape[0], chunk):
        d = m[None] - pix[start:start + chunk, None]  # [P,N,2] mean - pixel centre
        sigma = 0.5 * (cn[:, 0] * d[..., 0] ** 2 + cn[:, 2] * d[..., 1] ** 2) + cn[:, 1] * d[..., 0] * d[..., 1]
        alpha = torch.clamp_max(op * torch.exp(-sigma), ALPHA_MAX)
        alpha = torch.where((sigma >= 0) & (alpha >= ALPHA_MIN), alpha, torch.zeros_like(alpha))
        t_after = torch.cumprod(1 - alpha, dim=1)
        t_before = torch.cat([torch.ones_like(t_after[:, :1]), t_after[:, :-1]], 1)
        w = alpha * t_before * (t_after > T_MIN)
        outs.append(torch.cat([w @ col, w.sum(1, keepdim=True), w @ z[:, None]], 1))
    out = torch.cat(outs, 0) if outs else torch.zeros(0, 5, dtype=m.dtype, device=m.device)
    out = out.reshape(height, width, 5)
    return out[..., :3], out[..., 3:4], out[..., 4:5]


def rasterize(means, quats, scales, opacities, colors, viewmat, K, width, height, *, sh_degree=None,
              near_plane=0.01, far_plane=1e10, eps2d=0.3, background=None):
    """The brute-force twin of :func:`warpsky.rasterize`: returns rgb [H,W,3], alpha [H,W,1],
    depth [H,W,1] (not normalised by alpha)."""
    means2d, conics, depths, valid = project(means, quats, scales, viewmat, K, width, height, near_plane, far_plane, eps2d)
    rgb_colors = colors if sh_degree is None else sh_colors(means, colors, viewmat, sh_degree)
    rgb, alpha, depth = blend(means2d, conics, rgb_colors, opacities, depths, valid, width, height)
    if background is not None:
        rgb = rgb + (1 - alpha) * background
    return rgb, alpha, depth
