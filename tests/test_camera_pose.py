"""Camera-pose corrections applied to the scene (warpsky.camera_pose): the moved scene under the
photo's camera renders as the scene under the corrected camera, and the correction's gradient
through Warp's rasteriser agrees with the float64 reference and with finite differences."""

import pytest
import torch

import warpsky
from warpsky import reference
from warpsky.camera_pose import corrected_inputs, corrected_scene, corrected_viewmat, quat_multiply
from warpsky.strategy.ops import quat_to_rotmat

from gaussian_scenes import random_scene

DELTA = torch.tensor([0.02, -0.015, 0.01, 0.03, -0.02, 0.05], dtype=torch.float64)


def scene64(**kwargs):
    """random_scene in float64 with its camera rotation made orthonormal in float64 (the float32
    look-at is orthonormal only to about 1e-7, which the exact identities below would see)."""
    s = random_scene(**kwargs).to(torch.float64)
    u, _, vh = torch.linalg.svd(s.viewmat[:3, :3])
    s.viewmat[:3, :3] = u @ vh
    return s


def test_zero_correction_is_the_identity():
    s = scene64(n=7, seed=1)
    means, quats, _ = corrected_scene(s.means, s.quats, s.viewmat, torch.zeros(6, dtype=torch.float64))
    assert float((means - s.means).abs().max()) < 1e-14
    assert float((quats - s.quats).abs().max()) < 1e-15
    assert float((corrected_viewmat(s.viewmat, torch.zeros(6, dtype=torch.float64)) - s.viewmat).abs().max()) < 1e-15


def test_quaternion_product_composes_rotations():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(4, generator=g, dtype=torch.float64), torch.randn(3, 4, generator=g, dtype=torch.float64)
    a, b = a / a.norm(), b / b.norm(dim=1, keepdim=True)
    ab = quat_multiply(a, b)
    for i in range(3):
        assert float((quat_to_rotmat(ab)[i] - quat_to_rotmat(a[None])[0] @ quat_to_rotmat(b)[i]).abs().max()) < 1e-14


def test_moved_scene_in_camera_frame_equals_corrected_camera():
    """Camera-frame means and rotations of T(S) under W equal those of S under D @ W."""
    s = scene64(n=9, seed=2)
    means, quats, corrected = corrected_scene(s.means, s.quats, s.viewmat, DELTA)
    w, wd = s.viewmat, corrected_viewmat(s.viewmat, DELTA)
    assert torch.equal(corrected, wd)
    assert float((wd[:3, :3] @ wd[:3, :3].T - torch.eye(3, dtype=torch.float64)).abs().max()) < 1e-14
    cam_moved = means @ w[:3, :3].T + w[:3, 3]
    cam_true = s.means @ wd[:3, :3].T + wd[:3, 3]
    assert float((cam_moved - cam_true).abs().max()) < 1e-13
    for i in range(len(quats)):
        rot_moved = w[:3, :3] @ quat_to_rotmat(quats)[i]
        rot_true = wd[:3, :3] @ quat_to_rotmat(s.quats)[i]
        assert float((rot_moved - rot_true).abs().max()) < 1e-13
    assert torch.allclose(quats.norm(dim=1), s.quats.norm(dim=1), rtol=1e-14, atol=0)


@pytest.mark.parametrize("sh_degree", [None, 3])
def test_reference_render_of_moved_scene_equals_corrected_camera(sh_degree):
    """corrected_inputs under W renders exactly what the unmoved scene gives under D @ W, the
    view-dependent colour of SH degree 3 included, which the moved scene's own view directions
    (turned by T) would miss."""
    s = scene64(n=30, seed=3, sh_degree=sh_degree)
    means, quats, colors, degree, _ = corrected_inputs(s.means, s.quats, s.colors, sh_degree, s.viewmat, DELTA)
    moved = reference.rasterize(means, quats, s.scales, s.opacities, colors, s.viewmat, s.K, s.width, s.height,
                                sh_degree=degree)
    true = reference.rasterize(s.means, s.quats, s.scales, s.opacities, s.colors, corrected_viewmat(s.viewmat, DELTA),
                               s.K, s.width, s.height, sh_degree=sh_degree)
    assert float(true[1].max()) > 0.5  # the scene covers the image
    for a, b in zip(moved, true):
        assert float((a - b).abs().max()) < 1e-10
    if sh_degree:
        means, quats, _ = corrected_scene(s.means, s.quats, s.viewmat, DELTA)
        turned = reference.rasterize(means, quats, s.scales, s.opacities, s.colors, s.viewmat, s.K, s.width,
                                     s.height, sh_degree=sh_degree)
        assert float((turned[0] - true[0]).abs().max()) > 1e-3  # what the SH frame is worth here


def test_correction_gradcheck_float64():
    s = scene64(n=6, width=9, height=7, seed=4)

    def f(delta):
        means, quats, _ = corrected_scene(s.means, s.quats, s.viewmat, delta)
        rgb, alpha, _ = reference.rasterize(means, quats, s.scales, s.opacities, s.colors, s.viewmat, s.K,
                                            s.width, s.height)
        return rgb, alpha, corrected_viewmat(s.viewmat, delta)

    assert torch.autograd.gradcheck(f, (DELTA.clone().requires_grad_(),), eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("sh_degree", [None, 3])
def test_correction_gradient_through_warp_matches_reference(device, sh_degree):
    """d(loss)/d(delta) through corrected_inputs and warpsky.rasterize (float32, on each device)
    against the same through the float64 reference, that against the reference rendering the
    unmoved scene under D(delta) @ W (the camera's own derivative), and that against central
    differences."""
    s = scene64(n=40, seed=5, sh_degree=sh_degree)  # orthonormal W: the 1e-9 comparison with the camera needs it
    g = torch.Generator().manual_seed(9)
    cot = torch.randn(s.height, s.width, 3, generator=g, dtype=torch.float64), torch.randn(
        s.height, s.width, 1, generator=g, dtype=torch.float64)

    def weigh(rgb, alpha):
        return (rgb * cot[0].to(rgb)).sum() + (alpha * cot[1].to(alpha)).sum()

    def loss(render, dtype, dev, delta):
        sd = s.to(dtype, device=dev)
        means, quats, colors, degree, _ = corrected_inputs(sd.means, sd.quats, sd.colors, sh_degree, sd.viewmat, delta)
        return weigh(*render(means, quats, sd.scales, sd.opacities, colors, sd.viewmat, sd.K, s.width, s.height,
                             sh_degree=degree)[:2])

    def camera_loss(delta):
        sd = s.to(torch.float64)
        return weigh(*reference.rasterize(sd.means, sd.quats, sd.scales, sd.opacities, sd.colors,
                                          corrected_viewmat(sd.viewmat, delta), sd.K, s.width, s.height,
                                          sh_degree=sh_degree)[:2])

    d_ref = DELTA.clone().requires_grad_()
    g_ref, = torch.autograd.grad(loss(reference.rasterize, torch.float64, "cpu", d_ref), d_ref)
    d_cam = DELTA.clone().requires_grad_()
    g_cam, = torch.autograd.grad(camera_loss(d_cam), d_cam)
    d_w = DELTA.to(device, torch.float32).requires_grad_()
    g_w, = torch.autograd.grad(loss(warpsky.rasterize, torch.float32, device, d_w), d_w)
    assert float(g_ref.norm()) > 1.0  # the cotangent sees the correction
    assert float((g_cam - g_ref).norm() / g_ref.norm()) < 1e-9
    rel = float((g_w.double().cpu() - g_ref).norm() / g_ref.norm())
    assert rel < 1e-3, f"relative error of the correction's gradient {rel:.3g}"
    h = 1e-6
    with torch.no_grad():
        fd = torch.stack([(loss(reference.rasterize, torch.float64, "cpu", DELTA + h * e)
                           - loss(reference.rasterize, torch.float64, "cpu", DELTA - h * e)) / (2 * h)
                          for e in torch.eye(6, dtype=torch.float64)])
    assert float((fd - g_ref).norm() / g_ref.norm()) < 1e-6
