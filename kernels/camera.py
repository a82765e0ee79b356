"""The pinhole camera as the kernels read it.

Conventions (those of gsplat's ``rasterization()``): ``viewmat`` is world-to-camera with OpenCV
axes (x right, y down, z forward), ``x_cam = R x_world + t`` with R its upper-left 3x3 block
and t its last column; ``intrinsics`` is the pinhole matrix K [px] (fx, fy on the diagonal,
cx, cy in the last column); pixel centres lie at +0.5.

The matrices stay on the device as one-element arrays, so that a frame never reads them back
to the host; the functions below take ``viewmat[0]``.
"""

import warp as wp


@wp.struct
class Camera:
    """One pinhole camera: ``viewmat`` [1] world-to-camera, ``intrinsics`` [1] K [px], the image
    ``width`` and ``height`` [px], and the culling bounds ``near_plane`` <= camera z <=
    ``far_plane`` (world units)."""

    viewmat: wp.array(dtype=wp.mat44)
    intrinsics: wp.array(dtype=wp.mat33)
    width: int
    height: int
    near_plane: float
    far_plane: float


@wp.func
def camera_rotation(viewmat: wp.mat44) -> wp.mat33:
    """R, the world-to-camera rotation: the upper-left 3x3 block of ``viewmat``."""
    m = viewmat
    return wp.mat33(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@wp.func
def camera_translation(viewmat: wp.mat44) -> wp.vec3:
    """t, the last column of ``viewmat``: the world origin in camera coordinates."""
    return wp.vec3(viewmat[0, 3], viewmat[1, 3], viewmat[2, 3])


@wp.func
def camera_centre(viewmat: wp.mat44) -> wp.vec3:
    """The camera centre in world coordinates, ``-R^T t``."""
    return -(wp.transpose(camera_rotation(viewmat)) @ camera_translation(viewmat))


@wp.func
def pixel_ray(viewmat: wp.mat44, intrinsics: wp.mat33, u: float, v: float) -> wp.vec3:
    """R^T K^-1 [u, v, 1]: the world direction (not normalised) through the image point (u, v)
    [px], K^-1 by back substitution on K's upper triangle (the entries below its diagonal are
    not read, as ``warpsky.models.pixel_ray_directions`` reads none)."""
    K = intrinsics
    z = 1.0 / K[2, 2]
    y = (v - K[1, 2] * z) / K[1, 1]
    x = (u - K[0, 1] * y - K[0, 2] * z) / K[0, 0]
    return wp.transpose(camera_rotation(viewmat)) @ wp.vec3(x, y, z)


@wp.kernel
def pixel_rays_kernel(
    viewmat: wp.array(dtype=wp.mat44),
    intrinsics: wp.array(dtype=wp.mat33),
    offsets: wp.array(dtype=wp.vec2),
    jittered: int,
    width: int,
    unit: int,
    rays: wp.array(dtype=wp.vec3),
):
    """rays[p] = :func:`pixel_ray` through pixel p = y width + x (row y, column x) at (x + 0.5,
    y + 0.5), or with ``jittered`` at (x, y) + offsets[p]; unit length where ``unit``. Launch
    with dim = width * height (``offsets`` is not read when not ``jittered``: may be null)."""
    p = wp.tid()
    x = float(p % width)
    y = float(p / width)
    o = wp.vec2(0.5, 0.5)
    if jittered != 0:
        o = offsets[p]
    d = pixel_ray(viewmat[0], intrinsics[0], x + o[0], y + o[1])
    if unit != 0:
        d = wp.normalize(d)
    rays[p] = d
