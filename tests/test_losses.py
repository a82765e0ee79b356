"""Loss terms on hand-computable inputs, composition and pixel rays."""

import math

import pytest
import torch

from warpsky.config import LossConfig
from warpsky.losses import masked_dssim, mutual_distillation, photometric_loss, sky_aware_loss, total_variation
from warpsky.models.compose import compose_sky, pixel_ray_directions
from warpsky.ops.cubemap import pad_cubemap
from warpsky.ops.pixel_losses import pixel_losses
from warpsky.reference import quat_to_rotation


def test_masked_dssim():
    g = torch.Generator().manual_seed(0)
    target = torch.rand(16, 20, 3, generator=g)
    keep = torch.ones(16, 20, dtype=torch.bool)
    keep[4:9, 5:12] = False
    assert abs(masked_dssim(target.clone(), target, keep).item()) < 1e-6
    pred = target.clone()
    pred[4:9, 5:12] = torch.rand(5, 7, 3, generator=g)  # differences on transient pixels only
    assert abs(masked_dssim(pred, target, keep).item()) < 1e-6
    # constant images a, b: SSIM = (2ab + c1) / (a^2 + b^2 + c1), c1 = 1e-4
    a, b = 0.5, 0.25
    expected = 1 - (2 * a * b + 1e-4) / (a * a + b * b + 1e-4)
    got = masked_dssim(torch.full((16, 20, 3), a), torch.full((16, 20, 3), b), torch.ones(16, 20))
    assert got.item() == pytest.approx(expected, rel=1e-5)


def test_dssim_gives_no_gradient_to_transient_pixels():
    g = torch.Generator().manual_seed(1)
    target = torch.rand(12, 12, 3, generator=g)
    pred = torch.rand(12, 12, 3, generator=g, requires_grad=True)
    keep = torch.ones(12, 12)
    keep[3:6, 3:6] = 0
    masked_dssim(pred, target, keep).backward()
    assert pred.grad[3:6, 3:6].abs().max() == 0
    assert pred.grad[keep.bool()].abs().max() > 0


def test_sky_aware_loss_opaque_static_term():
    """The static half of L_o reads the pixels that are neither sky nor transient, and the
    switch removes it (the paper's L_o)."""
    from warpsky.config import LossConfig

    pred = target = torch.zeros(2, 2, 3)
    alpha = torch.full((2, 2, 1), 0.5)
    sky = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    transient = torch.tensor([[0.0, 1.0], [0.0, 0.0]])
    l = torch.zeros(1, 4)
    on = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, LossConfig(lambda_opaque=0.5))
    assert on["opaque"].item() == pytest.approx(-math.log(1e-6 + (1 - 1e-6) * 0.5), rel=1e-6)  # two static pixels
    assert on["total"].item() == pytest.approx(0.01 * on["opacity"].item() + 0.5 * on["opaque"].item(), rel=1e-6)
    off = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, LossConfig(opaque_static=False))
    assert "opaque" not in off


def test_sky_aware_loss_sky_level_term():
    """The appearance's sky level error enters the total with lambda_sky_level; weight 0 or no
    error (no sky colour match) leaves the term out."""
    from warpsky.config import LossConfig

    pred = target = torch.zeros(2, 2, 3)
    alpha = torch.full((2, 2, 1), 0.5)
    sky = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    transient = torch.zeros(2, 2)
    l = torch.zeros(1, 4)
    level = torch.tensor([0.3])
    cfg = LossConfig(lambda_sky_level=0.25)
    without = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, cfg)
    on = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, cfg, sky_level=level)
    assert "level" not in without and on["level"].item() == pytest.approx(0.3)
    assert on["total"].item() == pytest.approx(without["total"].item() + 0.25 * 0.3, rel=1e-6)
    off = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, LossConfig(lambda_sky_level=0.0), sky_level=level)
    # one photo's error (training's case) or several: the mean, and its gradient lambda / B each
    for errors in ([0.3], [0.3, 0.1, 0.2]):
        level = torch.tensor(errors, requires_grad=True)
        total = sky_aware_loss(pred, target, alpha, transient, sky, l, l, None, cfg, sky_level=level)["total"]
        total.backward()
        assert total.item() == pytest.approx(without["total"].item() + 0.25 * sum(errors) / len(errors), rel=1e-6)
        torch.testing.assert_close(level.grad, torch.full((len(errors),), 0.25 / len(errors)), rtol=1e-6, atol=0)
    assert "level" not in off
    with pytest.raises(ValueError, match="lambda_sky_level"):
        LossConfig(lambda_sky_level=-1.0)


def test_total_variation():
    const = torch.full((6, 2, 4, 4), 0.7)
    assert total_variation(const).item() == 0.0
    assert total_variation(const, seamless=False).item() == 0.0
    ramp = (0.25 * torch.arange(4.0)).expand(6, 2, 4, 4)  # steps of 0.25 along columns
    assert total_variation(ramp, seamless=False).item() == pytest.approx(0.0625, rel=1e-6)
    # one face of ones: 4 L unit differences of 6 L (L + 1) pairs in each direction
    L = 3
    one_face = torch.zeros(6, 1, L, L)
    one_face[4] = 1.0
    assert total_variation(one_face).item() == pytest.approx(2 * 4 * L / (6 * L * (L + 1)), rel=1e-6)


def _padded_tv(cubemap):
    """The seamless TV straight from pad_cubemap's padded faces: their differences, each
    direction's mean."""
    p = pad_cubemap(cubemap)
    dx = p[..., 1:-1, 1:] - p[..., 1:-1, :-1]
    dy = p[..., 1:, 1:-1] - p[..., :-1, 1:-1]
    return dx.square().mean() + dy.square().mean()


@pytest.mark.parametrize("shape", [(6, 3, 5, 5), (2, 6, 2, 4, 4), (6, 1, 1, 1)])
def test_seamless_total_variation_matches_padded_differences(shape):
    """total_variation (the torch twin in float64, the Warp kernels in float32: training's)
    gives the padded differences' TV and gradient: in float64 to 1e-12, in float32 to float32
    rounding; and passes gradcheck."""
    g = torch.Generator().manual_seed(3)
    cube = torch.rand(shape, generator=g, dtype=torch.float64, requires_grad=True)
    want = _padded_tv(cube)
    (want_grad,) = torch.autograd.grad(want, cube)
    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 1e-6)):
        c = cube.detach().to(dtype).requires_grad_(True)
        got = total_variation(c)
        (grad,) = torch.autograd.grad(got, c)
        assert got.dtype == dtype
        assert abs(got.item() - want.item()) <= tol * want.item()
        assert torch.allclose(grad.double(), want_grad, rtol=tol, atol=tol * want_grad.abs().max().item())
    assert torch.autograd.gradcheck(total_variation, (cube,))


def test_mutual_distillation():
    l_s = torch.tensor([[1.0, 2.0, 3.0]])
    l_b = torch.tensor([[1.0, 0.0, 4.0]])
    assert mutual_distillation(l_s, l_b).item() == pytest.approx(1.0)
    # both embeddings are pulled towards each other: d/dl_s = sign(l_s - l_b) / 3, d/dl_b its negative
    l_s.requires_grad_(True)
    l_b.requires_grad_(True)
    mutual_distillation(l_s, l_b).backward()
    torch.testing.assert_close(l_s.grad, torch.tensor([[0.0, 1.0, -1.0]]) / 3)
    torch.testing.assert_close(l_b.grad, -l_s.grad)


def test_sky_aware_loss_weights_and_switches():
    g = torch.Generator().manual_seed(2)
    pred, target = torch.rand(8, 8, 3, generator=g), torch.rand(8, 8, 3, generator=g)
    alpha = torch.rand(8, 8, 1, generator=g)
    transient = torch.zeros(8, 8, dtype=torch.bool)
    transient[:2] = True
    sky = torch.zeros(8, 8)
    sky[2:4] = 1
    l_s, l_b = torch.rand(1, 4, generator=g), torch.rand(1, 4, generator=g)
    T = torch.rand(6, 2, 3, 3, generator=g)
    cfg = LossConfig(mutual_distillation=True)
    assert not LossConfig().mutual_distillation, "the paper's L_md is off by default (it collapses l_b)"
    t = sky_aware_loss(pred, target, alpha, transient, sky, l_s, l_b, T, cfg)
    # the per-pixel terms (tests/test_pixel_losses.py checks them against their torch formulation)
    pixels = pixel_losses(pred, target, transient, alpha, sky, eps=cfg.opacity_eps)
    assert t["l1"] == pixels.l1 and t["opacity"] == pixels.sky_opacity and t["opaque"] == pixels.static_opacity
    expected = (0.8 * t["l1"] + 0.2 * t["dssim"] + 0.01 * t["opacity"] + 0.01 * t["opaque"] + 0.01 * t["tv"]
                + 0.1 * t["md"])
    torch.testing.assert_close(t["total"], expected)
    off = LossConfig(tv=False, mutual_distillation=False, pseudo_masks=False)
    t_off = sky_aware_loss(pred, target, alpha, transient, sky, l_s, l_b, T, off, sky_module=False)
    assert set(t_off) == {"l1", "dssim", "total"}
    assert t_off["l1"] == pixel_losses(pred, target, None, mask_transient=False, static_term=False).l1
    assert t_off["l1"] == (pred - target).abs().mean()


def test_photometric_loss_is_the_training_losss_l1_and_dssim_terms():
    """What a test-time fit of the appearance minimises: training's 0.8 L1 + 0.2 D-SSIM on the
    non-transient pixels (the opacity terms left out), also with another configuration's weights."""
    g = torch.Generator().manual_seed(4)
    pred, target = torch.rand(10, 12, 3, generator=g), torch.rand(10, 12, 3, generator=g)
    alpha, sky = torch.rand(10, 12, 1, generator=g), torch.zeros(10, 12)
    sky[:3] = 1
    transient = torch.zeros(10, 12)
    transient[5:8, 2:9] = 1
    for cfg in (LossConfig(), LossConfig(lambda_l1=0.5, lambda_ssim=0.5, ssim_window=7),
                LossConfig(pseudo_masks=False, mutual_distillation=False)):
        t = sky_aware_loss(pred, target, alpha, transient, sky, None, None, None, cfg)
        got = photometric_loss(pred, target, transient, cfg)
        torch.testing.assert_close(got, cfg.lambda_l1 * t["l1"] + cfg.lambda_ssim * t["dssim"], rtol=0, atol=0)
    keep = 1 - transient
    torch.testing.assert_close(photometric_loss(pred, target, transient),
                               0.8 * pixel_losses(pred, target, transient).l1 + 0.2 * masked_dssim(pred, target, keep))
    # transient pixels do not count; without pseudo masks they do (and the mask may be None)
    moved = pred.clone()
    moved[5:8, 2:9] = 1 - moved[5:8, 2:9]
    assert photometric_loss(moved, target, transient) == photometric_loss(pred, target, transient)
    unmasked = LossConfig(pseudo_masks=False)
    assert photometric_loss(moved, target, None, unmasked) != photometric_loss(pred, target, None, unmasked)


def test_compose_sky():
    rgb = torch.full((2, 3, 3), 0.2)
    alpha = torch.full((2, 3, 1), 0.5)
    sky = torch.full((2, 3, 3), 0.6)
    torch.testing.assert_close(compose_sky(rgb, alpha, sky), torch.full((2, 3, 3), 0.5))
    with pytest.raises(ValueError, match="alpha"):
        compose_sky(rgb, alpha[..., 0], sky)


def _intrinsics(f, cx, cy):
    return torch.tensor([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def test_pixel_ray_directions_centres_and_rotation():
    K = _intrinsics(10.0, 2.0, 1.5)
    d = pixel_ray_directions(torch.eye(4), K, 4, 3)
    assert d.shape == (3, 4, 3)
    expected00 = torch.nn.functional.normalize(torch.tensor([(0.5 - 2.0) / 10, (0.5 - 1.5) / 10, 1.0]), dim=0)
    torch.testing.assert_close(d[0, 0], expected00)
    torch.testing.assert_close(d[1, 1] + d[1, 2], torch.tensor([0.0, 0.0, 2 * d[1, 1, 2].item()]))  # symmetric about cx
    # camera turned 90 degrees about world y: camera z (forward) = world +x
    R = torch.tensor([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # world -> camera
    view = torch.eye(4)
    view[:3, :3] = R
    torch.testing.assert_close(pixel_ray_directions(view, K, 4, 3), d @ R)
    centre = pixel_ray_directions(view, _intrinsics(10.0, 0.5, 0.5), 1, 1)[0, 0]
    torch.testing.assert_close(centre, torch.tensor([1.0, 0.0, 0.0]))


def test_pixel_ray_directions_match_the_inverse_of_a_general_pinhole():
    # fx != fy, skew, off-centre principal point, a general rotation: R^T K^-1 [x + 0.5, y + 0.5, 1]
    K = torch.tensor([[40.0, 1.5, 13.0], [0.0, 35.0, 6.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    R = quat_to_rotation(torch.tensor([[0.8, 0.3, -1.1, 0.7]], dtype=torch.float64))[0]
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = R
    view[:3, 3] = torch.tensor([0.4, -2.0, 5.0], dtype=torch.float64)  # the translation plays no part
    d = pixel_ray_directions(view, K, 7, 5)
    ys, xs = torch.meshgrid(torch.arange(5.0, dtype=torch.float64), torch.arange(7.0, dtype=torch.float64), indexing="ij")
    pixels = torch.stack([xs + 0.5, ys + 0.5, torch.ones_like(xs)], dim=-1)
    expected = torch.nn.functional.normalize((R.T @ torch.linalg.inv(K) @ pixels.reshape(-1, 3).T).T, dim=-1)
    assert d.dtype == torch.float64
    torch.testing.assert_close(d.reshape(-1, 3), expected, rtol=0, atol=1e-14)


def test_unnormalised_rays_point_the_same_way_and_look_the_sky_up_alike():
    """``unit=False`` (what training hands the cubemap lookup): the unit rays times a positive
    length per pixel, jittered by the same draws, and the lookup along them the same to float
    rounding (it reads the direction alone)."""
    from warpsky.ops.cubemap import cubemap_lookup

    K = _intrinsics(9.0, 3.5, 2.0)
    R = quat_to_rotation(torch.tensor([[0.3, -0.5, 0.9, 0.2]]))[0]
    view = torch.eye(4)
    view[:3, :3] = R
    for jitter in (False, True):
        unit, raw = (pixel_ray_directions(view, K, 7, 4, jitter=jitter, generator=torch.Generator().manual_seed(3),
                                          unit=u) for u in (True, False))
        length = raw.norm(dim=-1, keepdim=True)
        assert (length > 0.5).all()
        torch.testing.assert_close(raw / length, unit, rtol=0, atol=1e-6)
        cube = torch.rand(6, 3, 8, 8, generator=torch.Generator().manual_seed(4))
        torch.testing.assert_close(cubemap_lookup(raw.reshape(-1, 3), cube), cubemap_lookup(unit.reshape(-1, 3), cube),
                                   rtol=0, atol=1e-5)


def test_pixel_ray_jitter_stays_in_pixel():
    K = _intrinsics(8.0, 3.0, 2.0)
    d = pixel_ray_directions(torch.eye(4), K, 6, 4, jitter=True, generator=torch.Generator().manual_seed(0))
    u = 8.0 * d[..., 0] / d[..., 2] + 3.0 - torch.arange(6.0)
    v = 8.0 * d[..., 1] / d[..., 2] + 2.0 - torch.arange(4.0)[:, None]
    assert (u >= -1e-5).all() and (u < 1 + 1e-5).all() and (v >= -1e-5).all() and (v < 1 + 1e-5).all()
    assert (u - 0.5).abs().max() > 0.05  # really jittered
    again = pixel_ray_directions(torch.eye(4), K, 6, 4, jitter=True, generator=torch.Generator().manual_seed(0))
    assert torch.equal(d, again)


def test_pixel_ray_jitter_is_the_jittered_pinhole_ray():
    """The jittered rays are R^T K^-1 [x + u, y + v, 1] of the generator's draws (u, v) [H, W, 2],
    normalised (float64, to 1e-14; the step computes the offset's part as a product of its own)."""
    K = torch.tensor([[40.0, 1.5, 13.0], [0.0, 35.0, 6.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    view = torch.eye(4, dtype=torch.float64)
    view[:3, :3] = quat_to_rotation(torch.tensor([[0.8, 0.3, -1.1, 0.7]], dtype=torch.float64))[0]
    d = pixel_ray_directions(view, K, 7, 5, jitter=True, generator=torch.Generator().manual_seed(4))
    uv = torch.rand(5, 7, 2, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    ys, xs = torch.meshgrid(torch.arange(5.0, dtype=torch.float64), torch.arange(7.0, dtype=torch.float64), indexing="ij")
    pixels = torch.stack([xs + uv[..., 0], ys + uv[..., 1], torch.ones_like(xs)], dim=-1)
    expected = torch.nn.functional.normalize((view[:3, :3].T @ torch.linalg.inv(K) @ pixels.reshape(-1, 3).T).T, dim=-1)
    torch.testing.assert_close(d.reshape(-1, 3), expected, rtol=0, atol=1e-14)


def _expected_rays(view, K, w, h, uv, unit):
    """R^T K^-1 [x + u, y + v, 1] in float64 for offsets uv [h w, 2] (row-major pixels)."""
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    uv = uv.double().reshape(h, w, 2)
    pixels = torch.stack([xs + uv[..., 0], ys + uv[..., 1], torch.ones_like(xs)], dim=-1).reshape(-1, 3)
    rays = (view[:3, :3].double().T @ torch.linalg.inv(K.double()) @ pixels.T).T
    return (torch.nn.functional.normalize(rays, dim=-1) if unit else rays).reshape(h, w, 3)


@pytest.mark.parametrize("jitter", [False, True])
@pytest.mark.parametrize("unit", [False, True])
def test_float32_rays_of_the_warp_launch_are_the_pinhole_rays(device, jitter, unit):
    """float32 with no gradient asked of the camera: the rays of one Warp launch
    (warpsky.ops.rays), R^T K^-1 [x + u, y + v, 1] of a general pinhole (skew, fx != fy, off
    centre, K[2, 2] != 1) to float32 rounding, at pixel centres or the generator's draws (the
    same draws as the torch formula's), on each device."""
    K = torch.tensor([[40.0, 1.5, 13.0], [0.0, 35.0, 6.0], [0.0, 0.0, 1.0]]) * 1.25  # a scaled K: the same camera
    view = torch.eye(4)
    view[:3, :3] = quat_to_rotation(torch.tensor([[0.8, 0.3, -1.1, 0.7]]))[0]
    view[:3, 3] = torch.tensor([0.4, -2.0, 5.0])
    K, view = K.to(device), view.to(device)
    w, h = 9, 5
    gen = lambda: torch.Generator(device).manual_seed(4)  # noqa: E731
    d = pixel_ray_directions(view, K, w, h, jitter=jitter, generator=gen() if jitter else None, unit=unit)
    uv = torch.rand(h * w, 2, generator=gen(), device=device) if jitter else torch.full((h * w, 2), 0.5)
    assert d.shape == (h, w, 3) and d.dtype == torch.float32 and d.device.type == device.type
    expected = _expected_rays(view.cpu(), K.cpu(), w, h, uv.cpu(), unit)
    torch.testing.assert_close(d.cpu().double(), expected, rtol=1e-6, atol=1e-6)


def test_rays_stay_differentiable_in_the_camera():
    """A camera in an autograd graph (pose refinement) takes the torch formula: the rays'
    gradient reaches viewmat, equal to the float64 formula's."""
    K = _intrinsics(9.0, 3.5, 2.0)
    view = torch.eye(4)
    view[:3, :3] = quat_to_rotation(torch.tensor([[0.3, -0.5, 0.9, 0.2]]))[0]
    weights = torch.rand(4, 7, 3, generator=torch.Generator().manual_seed(1))
    grads = []
    for dtype in (torch.float32, torch.float64):
        v = view.to(dtype).detach().clone().requires_grad_(True)
        (pixel_ray_directions(v, K.to(dtype), 7, 4) * weights.to(dtype)).sum().backward()
        grads.append(v.grad)
    assert grads[0].abs().sum() > 0
    torch.testing.assert_close(grads[0].double(), grads[1], rtol=1e-5, atol=1e-6)


def test_bad_loss_inputs_raise():
    img = torch.zeros(4, 4, 3)
    with pytest.raises(ValueError, match="mask"):
        masked_dssim(img, img, torch.ones(4, 5))
    with pytest.raises(ValueError, match="pred"):
        masked_dssim(img, torch.zeros(4, 4, 1), torch.ones(4, 4))
    with pytest.raises(ValueError, match="alpha"):
        sky_aware_loss(img, img, torch.zeros(4, 4, 3), torch.zeros(4, 4), torch.ones(4, 4), None, None, None)
    with pytest.raises(ValueError, match="cubemap"):
        total_variation(torch.zeros(5, 1, 2, 2))
    with pytest.raises(ValueError, match="l_s"):
        mutual_distillation(torch.zeros(1, 3), torch.zeros(1, 4))
    with pytest.raises(ValueError, match="viewmat"):
        pixel_ray_directions(torch.eye(3), torch.eye(3), 2, 2)
