"""Rung 4: extremes. Each case asserts the value it expects and that values and gradients are
finite."""

import math

import pytest
import torch

import warpsky

from compare import assert_forward_close, assert_grads_close, render_both
from gaussian_scenes import Scene, random_scene


def on_axis(device, z=4.0, scale=0.1, opacity=0.8, n=1, width=9, height=9, f=20.0, depth_step=0.0, seed=0):
    """n Gaussians on the optical axis of an identity camera, projecting onto the centre of
    pixel (width // 2, height // 2); the i-th lies ``i * depth_step`` further away."""
    g = torch.Generator().manual_seed(seed)
    means = torch.zeros(n, 3)
    means[:, 2] = z + depth_step * torch.arange(n)
    K = torch.tensor([[f, 0.0, width // 2 + 0.5], [0.0, f, height // 2 + 0.5], [0.0, 0.0, 1.0]])
    s = Scene(means, torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1), torch.full((n, 3), float(scale)),
              torch.full((n,), float(opacity)), torch.rand(n, 3, generator=g), torch.eye(4), K, width, height)
    return Scene(**{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in vars(s).items()})


def render(scene: Scene, requires_grad=True):
    s = scene.to(torch.float32, requires_grad=requires_grad)
    rgb, alpha, meta = warpsky.rasterize(*s.args(), **s.options())
    return s, rgb, alpha, meta


def backward_finite(s: Scene, rgb, alpha, meta):
    (rgb.sum() + alpha.sum() + meta["depth"].sum()).backward()
    for name, p in s.params().items():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), f"{name} gradient is not finite"
    return {name: p.grad for name, p in s.params().items()}


@pytest.mark.parametrize("scale", [1e-7, 0.0])
def test_point_like_gaussian_is_the_eps2d_blob(device, scale):
    """A vanishing (or zero, i.e. degenerate) covariance leaves only eps2d = 0.3 px^2."""
    s, rgb, alpha, meta = render(on_axis(device, scale=scale, opacity=0.8))
    a = alpha[..., 0].cpu()
    assert a[4, 4].item() == pytest.approx(0.8, rel=1e-5)
    assert a[4, 5].item() == pytest.approx(0.8 * math.exp(-0.5 / 0.3), rel=1e-4)
    assert a[4, 6].item() == 0.0  # 0.8 exp(-4/0.6) < 1/255
    grads = backward_finite(s, rgb, alpha, meta)
    if scale == 0.0:
        assert float(grads["scales"].abs().max()) == 0.0, "d cov / d scale vanishes at scale 0"


def test_point_like_scene_matches_reference(device):
    scene = random_scene(n=30, seed=4, scale_range=(1e-7, 2e-7), device=device)
    out_w, out_r, g_w, g_r, _ = render_both(scene)
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


def test_huge_gaussian_covers_the_image_with_its_opacity(device):
    s, rgb, alpha, meta = render(on_axis(device, scale=1e3, opacity=0.6, width=21, height=13))
    assert float((alpha.detach() - 0.6).abs().max()) < 1e-5
    assert meta["radii"][0].item() > 1000
    backward_finite(s, rgb, alpha, meta)


def test_huge_scene_matches_reference(device):
    scene = random_scene(n=20, seed=6, scale_range=(1e2, 1e3), device=device)
    out_w, out_r, g_w, g_r, _ = render_both(scene)
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


@pytest.mark.parametrize("z,visible", [(-1.0, False), (0.0, False), (0.00999, False), (0.01, True), (0.02, True)])
def test_behind_camera_and_near_plane(device, z, visible):
    """z < near_plane (0.01) is culled; z == near_plane is kept."""
    scene = on_axis(device, z=z, scale=1e-3, opacity=0.7)
    scene.background = torch.tensor([0.1, 0.2, 0.3], device=device)
    s, rgb, alpha, meta = render(scene)
    assert (meta["radii"][0].item() > 0) == visible
    if visible:
        assert alpha[4, 4, 0].item() == pytest.approx(0.7, rel=1e-4)
    else:
        assert float(alpha.detach().abs().max()) == 0.0
        assert float((rgb - s.background).detach().abs().max()) == 0.0
    grads = backward_finite(s, rgb, alpha, meta)
    if not visible:
        assert float(grads["means"].abs().max()) == 0.0 and float(grads["opacities"].abs().max()) == 0.0


def test_opacity_zero_and_one(device):
    s, rgb, alpha, meta = render(on_axis(device, opacity=0.0))
    assert meta["radii"][0].item() == 0 and float(alpha.detach().max()) == 0.0
    backward_finite(s, rgb, alpha, meta)
    s, rgb, alpha, meta = render(on_axis(device, opacity=1.0, scale=0.2))
    assert alpha[4, 4, 0].item() == pytest.approx(0.999, abs=1e-6), "alpha is clamped at 0.999"
    grads = backward_finite(s, rgb, alpha, meta)
    assert float(grads["opacities"][0]) > 0.0, "pixels below the clamp still pass gradient to opacity"
    scene = random_scene(n=30, seed=8, device=device)
    scene.opacities[::2] = 1.0
    scene.opacities[1::4] = 0.0
    out_w, out_r, g_w, g_r, _ = render_both(scene)
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


@pytest.mark.parametrize("opacity", [0.5, 0.01])
def test_thousands_of_gaussians_on_one_pixel(device, opacity):
    """5,000 Gaussians on a 1x1 image: blending stops before T <= 1e-4, so exactly
    n = ceil(log(1e-4) / log(1 - o)) - 1 of them contribute and alpha = 1 - (1 - o)^n."""
    n = 5000
    s, rgb, alpha, meta = render(on_axis(device, n=n, opacity=opacity, width=1, height=1, depth_step=1e-3))
    used = math.ceil(math.log(1e-4) / math.log(1 - opacity)) - 1
    assert 0.0 <= alpha.item() <= 1.0
    assert alpha.item() == pytest.approx(1 - (1 - opacity) ** used, abs=2e-6)
    weights = opacity * (1 - opacity) ** torch.arange(used, dtype=torch.float64)
    want_rgb = (weights[:, None] * s.colors[:used].detach().cpu().double()).sum(0)
    assert rgb[0, 0].cpu().double().tolist() == pytest.approx(want_rgb.tolist(), abs=1e-5)
    grads = backward_finite(s, rgb, alpha, meta)
    assert float(grads["colors"][used:].abs().max()) == 0.0, "Gaussians after the stop get no gradient"
    assert float(grads["colors"][used - 1].abs().min()) > 0.0


def test_far_away_points(device):
    s, rgb, alpha, meta = render(on_axis(device, z=1e6, scale=1.0, opacity=0.9))
    assert alpha[4, 4, 0].item() == pytest.approx(0.9, rel=1e-4)
    assert meta["depth"][4, 4, 0].item() == pytest.approx(0.9e6, rel=1e-4)
    backward_finite(s, rgb, alpha, meta)


@pytest.mark.parametrize("width,height", [(1, 1), (1000, 1), (1, 1000)])
def test_degenerate_image_sizes(device, width, height):
    scene = random_scene(n=30, width=width, height=height, seed=10, background="image", device=device)
    scene.K = torch.tensor([[30.0, 0, width / 2], [0, 30.0, height / 2], [0, 0, 1]], device=device)
    out_w, out_r, g_w, g_r, _ = render_both(scene)
    assert float(out_r[1].max()) > 0.1, "the scene must cover the image"
    assert_forward_close(out_w, out_r)
    assert_grads_close({k: v for k, v in g_w.items() if g_r[k].norm() > 0}, {k: v for k, v in g_r.items() if v.norm() > 0})


def test_zero_gaussians_give_the_background(device):
    bg = torch.rand(7, 5, 3, device=device, requires_grad=True)
    empty = torch.zeros(0, 3, device=device)
    rgb, alpha, meta = warpsky.rasterize(empty, torch.zeros(0, 4, device=device), empty, torch.zeros(0, device=device),
                                         empty, torch.eye(4, device=device), torch.eye(3, device=device), 5, 7, background=bg)
    assert torch.equal(rgb, bg) and float(alpha.detach().abs().max()) == 0.0
    assert float(meta["depth"].detach().abs().max()) == 0.0
    cot = torch.rand_like(bg)
    (rgb * cot).sum().backward()
    assert torch.equal(bg.grad, cot)
