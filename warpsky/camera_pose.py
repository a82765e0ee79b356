"""Small rigid corrections of a camera's pose, applied to the scene so the rasteriser needs no
camera gradients (training-camera refinement, ``TrainConfig.lr_pose``).

A correction is a tangent ``delta`` [6]: ``omega`` [3] (rotation vector, radians) and ``tau`` [3]
(translation, world units), both in the camera's frame. Its rigid transform is
``D = [R(q) | tau]`` with ``q = normalise(1, omega / 2)`` (w, x, y, z): for small ``omega`` a
rotation by about ``|omega|`` about ``omega``, smooth at zero, where ``D`` is the identity. The
corrected camera's world-to-camera matrix is ``D @ viewmat``.

Rendering the scene S under ``D @ W`` gives the image of rendering ``T(S)`` under ``W``, with
``T = W^-1 D W``: :func:`corrected_scene` moves the Gaussians by ``T`` (their means and their
rotations), which the rasteriser differentiates already, so the correction's gradient comes
through torch. The moved scene's view directions are those of the corrected camera turned by
``T``'s rotation, while the SH coefficients stay in the world frame, so with SH degree > 0
:func:`corrected_inputs` evaluates the colours itself, along the corrected camera's rays to the
unmoved means (:func:`warpsky.reference.sh_colors`, in torch), and hands the rasteriser RGB.
"""

from __future__ import annotations

import torch

from warpsky.reference import sh_colors
from warpsky.strategy.ops import quat_to_rotmat


def stored_to_world(extent: float) -> torch.Tensor:
    """[6] factors from a correction as training stores it (rotation [rad], translation in scene
    extents: :class:`warpsky.train.poses.PoseRefiner`) to ``delta`` (translation in world units)."""
    return torch.tensor([1.0, 1.0, 1.0, extent, extent, extent])


def correction_quat(omega: torch.Tensor) -> torch.Tensor:
    """Unit quaternion [4] (w, x, y, z) of the rotation vector ``omega`` [3] (radians):
    ``normalise(1, omega / 2)``."""
    q = torch.cat([omega.new_ones(1), 0.5 * omega])
    return q / q.norm()


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of quaternions (w, x, y, z): ``a`` [4], ``b`` [N,4] -> [N,4]
    (the rotation ``b`` followed by ``a``)."""
    aw, av = a[0], a[1:]
    bw, bv = b[:, :1], b[:, 1:]
    w = aw * bw - bv @ av[:, None]
    v = aw * bv + bw * av + torch.linalg.cross(av.expand_as(bv), bv, dim=-1)
    return torch.cat([w, v], dim=1)


def _corrected(viewmat: torch.Tensor, q: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``D @ viewmat`` [4,4] for D = [R(q) | tau] (module doc)."""
    rot = quat_to_rotmat(q[None])[0]
    top = torch.cat([rot @ viewmat[:3, :3], (rot @ viewmat[:3, 3] + tau)[:, None]], dim=1)
    return torch.cat([top, viewmat[3:]], dim=0)


def corrected_viewmat(viewmat: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """The corrected world-to-camera matrix ``D @ viewmat`` [4,4] (module doc; ``delta`` [6])."""
    return _corrected(viewmat, correction_quat(delta[:3]), delta[3:])


def corrected_scene(means: torch.Tensor, quats: torch.Tensor, viewmat: torch.Tensor,
                    delta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The Gaussians moved by ``T = W^-1 D W`` (module doc): ``means`` [N,3] world units and
    ``quats`` [N,4] (w, x, y, z, any norm) under ``viewmat`` W [4,4] world-to-camera, ``delta``
    [6]; returns the moved means [N,3] and quats [N,4] (norms kept), so that rendering them
    under W gives the image of the scene under ``D @ W``, and ``D @ W`` [4,4] itself (what
    :func:`corrected_viewmat` gives). Differentiable in all four."""
    q = correction_quat(delta[:3])
    corrected = _corrected(viewmat, q, delta[3:])
    r, t = viewmat[:3, :3], viewmat[:3, 3]
    # T = W^-1 (D W): rotation R^T (Rd R), shift R^T ((Rd t + tau) - t); its quaternion is D's
    # conjugated into the world frame: the same angle about R^T times D's axis
    q_t = torch.cat([q[:1], r.T @ q[1:]])
    rot_t = r.T @ corrected[:3, :3]
    shift = r.T @ (corrected[:3, 3] - t)
    return means @ rot_t.T + shift, quat_multiply(q_t, quats), corrected


def corrected_inputs(means: torch.Tensor, quats: torch.Tensor, colors: torch.Tensor, sh_degree: int | None,
                     viewmat: torch.Tensor, delta: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int | None, torch.Tensor]:
    """What a rasteriser takes, with ``viewmat`` W itself, to render the scene under ``D @ W``:
    the moved means [N,3] and quats [N,4] (:func:`corrected_scene`), the colours and the degree
    to pass with them, and ``D @ W`` [4,4]. ``colors`` [N,3] RGB (``sh_degree`` None) or
    [N,K,3] SH coefficients of ``sh_degree``; with degree > 0 they come back as the RGB [N,3]
    seen along the corrected camera's rays (module doc) and the degree as None, with degree 0
    (or RGB) as given, since their colour has no direction. Differentiable in every tensor."""
    moved, turned, corrected = corrected_scene(means, quats, viewmat, delta)
    if sh_degree:
        colors, sh_degree = sh_colors(means, colors, corrected, sh_degree), None
    return moved, turned, colors, sh_degree, corrected
