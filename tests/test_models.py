"""SkyAwareModel and its parts: shapes, ablation switches, gradients."""

import dataclasses
import math

import pytest
import torch

from warpsky.config import ModelConfig, RunConfig, with_ablation
from warpsky.models import LearnedBackground, NeuralSky, SkyAwareModel, compose_sky, positional_encoding
from warpsky.models.appearance import SH_C0, bake_dc, bake_residual, dc_colors, init_gaussian_features

SMALL = ModelConfig(
    embedding_dim=8,
    encoder_input_size=32,
    encoder_channels=(4, 8),
    cubemap_channels=3,
    cubemap_size=8,
    sky_hidden=16,
    direction_freqs=2,
    fine_sky_input_size=8,
    fine_sky_channels=(4, 4),
    fine_sky_dim=6,
    feature_freqs=2,
    appearance_hidden=16,
)


def small(**changes) -> SkyAwareModel:
    torch.manual_seed(0)
    return SkyAwareModel(dataclasses.replace(SMALL, **changes))


def inputs(b=1, h=20, w=30):
    g = torch.Generator().manual_seed(1)
    photo = torch.rand(b, 3, h, w, generator=g)
    sky = torch.zeros(b, 1, h, w)
    sky[..., : h // 2, :] = 1
    return photo, sky, 1 - sky


def gaussians(model, n=50):
    g = torch.Generator().manual_seed(2)
    means = torch.randn(n, 3, generator=g)
    sh = 0.3 * torch.randn(n, 4, 3, generator=g)
    return means, sh, model.init_features(means)


def test_shapes():
    m = small()
    a = m(*inputs(b=2))
    E = SMALL.embedding_dim
    assert a.l_s.shape == (2, E) and a.l_b.shape == (2, E)
    assert a.l_sf.shape == (2, E + SMALL.fine_sky_dim)
    assert a.sky_cubemap.shape == (2, 6, 3, 8, 8)
    assert 0 < a.sky_cubemap.min() and a.sky_cubemap.max() < 1
    means, sh, F = gaussians(m)
    assert F.shape == (50, 3 + 6 * SMALL.feature_freqs)
    assert m.bake_colors(sh, F, a, index=1).shape == sh.shape
    assert m.bake_colors(sh[:, 0], F, a).shape == (50, 3)
    assert m.sky_colors(torch.randn(4, 5, 3), a).shape == (4, 5, 3)


def test_bake_of_an_sh_pair_is_the_bake_of_its_concatenation():
    """bake_colors of (DC, higher bands), as training passes the Gaussians' sh0 and shN, gives the
    same SH and the same gradients as of their concatenation (float64, exactly: the same ops on
    the same values), with and without the building colour match."""
    m = small().double()
    with torch.no_grad():
        a = m(*[x.double() for x in inputs(b=2)])
    _, sh, F = gaussians(m)
    F = F.double()
    matched = dataclasses.replace(a, colour_gain=torch.tensor([[1.2, 0.9, 1.0]] * 2, dtype=torch.float64),
                                  colour_offset=torch.tensor([[0.05, -0.1, 0.0]] * 2, dtype=torch.float64))
    for app in (a, matched):
        pair = [sh[:, :1].double().clone().requires_grad_(), sh[:, 1:].double().clone().requires_grad_()]
        whole = torch.cat([p.detach() for p in pair], dim=1).requires_grad_()
        v = torch.randn(sh.shape, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
        from_pair, from_whole = m.bake_colors(tuple(pair), F, app, index=1), m.bake_colors(whole, F, app, index=1)
        assert torch.equal(from_pair, from_whole)
        (from_pair * v).sum().backward()
        (from_whole * v).sum().backward()
        assert torch.equal(torch.cat([p.grad for p in pair], dim=1), whole.grad)


def test_positional_encoding_values():
    x = torch.tensor([[0.5, 0.0, -0.25]])
    s = math.sqrt(0.5)
    expected = torch.tensor([[0.5, 0.0, -0.25, 1.0, 0.0, -s, 0.0, 1.0, s]])
    torch.testing.assert_close(positional_encoding(x, 1), expected)
    assert positional_encoding(torch.zeros(7, 3), 4).shape == (7, 27)
    F = init_gaussian_features(torch.tensor([[0.0, 0.0, 0.0], [4.0, 2.0, 1.0]]), 0)
    torch.testing.assert_close(F, torch.tensor([[-1.0, -0.5, -0.25], [1.0, 0.5, 0.25]]))


def test_bake_moves_the_rendered_dc_colour_by_the_residual():
    sh = torch.randn(10, 9, 3)
    r = torch.randn(10, 3)
    baked = bake_residual(sh, r)
    torch.testing.assert_close(dc_colors(baked), dc_colors(sh) + r)
    assert torch.equal(baked[:, 1:], sh[:, 1:])
    torch.testing.assert_close(dc_colors(sh), SH_C0 * sh[:, 0] + 0.5)


def test_bake_dc_moves_the_dc_colour_by_the_residual_of_its_image():
    """bake_dc: the baked DC's colour is the DC colour plus the MLP's residual of that colour,
    the features and the code concat(l_sf, l_b) (float64), and bake_colors of an SH pair under
    an appearance of two images bakes image 1's code."""
    m = small().double()
    with torch.no_grad():
        a = m(*[x.double() for x in inputs(b=2)])
    _, sh, F = gaussians(m)
    sh, F = sh.double(), F.double()
    dc = sh[:, :1]
    baked = bake_dc(m.appearance_mlp, dc, F, a.l_sf[1:], a.l_b[1:])
    residual = m.appearance_mlp(SH_C0 * dc[:, 0] + 0.5, F, torch.cat([a.l_sf[1], a.l_b[1]]))
    torch.testing.assert_close(dc_colors(baked), dc_colors(dc) + residual, rtol=1e-12, atol=1e-12)
    assert residual.abs().max() > 1e-4  # the MLP moves the colour at all
    whole = m.bake_colors((dc, sh[:, 1:]), F, a, index=1)
    assert torch.equal(whole[:, :1], baked) and torch.equal(whole[:, 1:], sh[:, 1:])


def param_names(m):
    return {n for n, _ in m.named_parameters()}


def test_no_sky_module_removes_sky_and_fine_encoder():
    full, off = small(), small(sky_module=False)
    assert any(n.startswith("sky.") for n in param_names(full))
    assert not any(n.startswith(("sky.", "fine_sky.")) for n in param_names(off))
    a = off(*inputs())
    assert a.sky_cubemap is None and torch.equal(a.l_sf, a.l_s)
    with pytest.raises(ValueError, match="sky"):
        off.sky_colors(torch.randn(3, 3), a)


def test_learned_background_replaces_the_sky():
    off = small(sky_module=False)
    assert small().background is None  # with a sky module the sky is the background
    a = off(*inputs(b=2))
    # starts mid grey for every photo (the embedding head starts at zero)
    torch.testing.assert_close(a.background, torch.full((2, 3), 0.5), rtol=0, atol=0)
    with torch.no_grad():
        off.background.head.weight.fill_(0.1)
    b = off(*inputs(b=2))
    torch.testing.assert_close(b.background, 0.5 + 0.1 * b.l_b.sum(1, keepdim=True).expand(2, 3))
    rgb, alpha = torch.full((2, 2, 3), 0.2), torch.full((2, 2, 1), 0.25)
    torch.testing.assert_close(compose_sky(rgb, alpha, a.background[0].expand_as(rgb)),
                               torch.full((2, 2, 3), 0.2 + 0.75 * 0.5))
    with pytest.raises(ValueError, match="l_b"):
        LearnedBackground(8)(None)
    with pytest.raises(ValueError, match="l_b must be None"):
        LearnedBackground(0)(torch.zeros(1, 8))


def test_masks_only_model_has_no_encoders_and_ignores_the_photo():
    m = small(appearance_model=False)
    names = param_names(m)
    assert not any(n.startswith(("building_encoder.", "sky_encoder.", "fine_sky.", "appearance_mlp.")) for n in names)
    assert any(n.startswith("sky.") for n in names) and m.feature_dim == 0
    photo, sky, static = inputs(b=2)
    a, b = m(photo, sky, static), m(torch.rand_like(photo), sky, static)
    assert a.l_b is None and a.l_s.shape == (2, 0)
    torch.testing.assert_close(a.sky_cubemap, b.sky_cubemap, rtol=0, atol=0)  # one static sky
    means, sh, F = gaussians(m)
    assert F is None and m.bake_colors(sh, F, a) is sh  # the Gaussians' own colours
    with pytest.raises(ValueError, match="l_b must be None"):
        m.appearance_from(a.l_s, torch.zeros(2, SMALL.embedding_dim))
    with pytest.raises(ValueError, match="l_b must be None"):
        small().appearance_from(a.l_s, None)
    bg = small(appearance_model=False, sky_module=False)
    assert {n for n in param_names(bg)} == {"background.color"}
    torch.testing.assert_close(bg(photo, sky, static).background, torch.full((2, 3), 0.5), rtol=0, atol=0)


def test_no_implicit_cubemap_uses_directions():
    m = small(implicit_cubemap=False)
    assert m.sky.implicit is None and "sky.implicit" not in param_names(m)
    assert "sky.implicit" in param_names(small())
    a = m(*inputs())
    assert a.sky_cubemap.shape == (1, 6, 3, 8, 8)
    assert not torch.allclose(a.sky_cubemap[0, 0], a.sky_cubemap[0, 1])  # depends on direction


@pytest.mark.parametrize("implicit", [True, False])
@pytest.mark.parametrize("images", [1, 2])
def test_neural_sky_is_its_1x1_convolutions(implicit, images):
    """The neural sky's texel-major matrix products are its layers as 1x1 convolutions over the
    cubemap (float64; one image, whose l_s term joins the first layer's bias, and two), in value
    and in every parameter's gradient."""
    torch.manual_seed(0)
    sky = NeuralSky(embedding_dim=5, channels=3, size=6, hidden=7, implicit_cubemap=implicit).double()
    l_s = torch.randn(images, 5, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(images, 6, 3, 6, 6, dtype=torch.float64)

    def as_convolutions():
        texel = sky.texel_in(sky.texel_inputs()).unsqueeze(0) + sky.embedding_in(l_s)[:, None, :, None, None]
        return sky.body(texel.reshape(6 * images, -1, 6, 6)).reshape(images, 6, 3, 6, 6)

    grads = []
    for f in (sky, as_convolutions):
        out = f(l_s) if f is sky else f()
        sky.zero_grad()
        l_s.grad = None
        (out * weights).sum().backward()
        grads.append((out.detach(), l_s.grad.clone(), {n: p.grad.clone() for n, p in sky.named_parameters()}))
    (out, g_l, g_p), (ref, ref_l, ref_p) = grads
    assert out.shape == (images, 6, 3, 6, 6)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(g_l, ref_l, rtol=1e-12, atol=1e-14)
    assert g_p.keys() == ref_p.keys()
    for name in ref_p:
        torch.testing.assert_close(g_p[name], ref_p[name], rtol=1e-12, atol=1e-14, msg=name)


def test_fine_sky_encoder_switch():
    m, off = small(), small(fine_sky_encoder=False)
    assert "fine_sky.head.weight" in param_names(m) and not any(n.startswith("fine_sky") for n in param_names(off))
    photo, sky, static = inputs()
    for model, sees_sky in ((m, True), (off, False)):
        l_s, l_b = model.encode(photo, sky, static)
        means, sh, F = gaussians(model)
        c1 = torch.zeros(1, 6, 3, 8, 8)
        c2 = torch.ones(1, 6, 3, 8, 8)
        b1 = model.bake_colors(sh, F, model.appearance_from(l_s, l_b, sky_cubemap=c1))
        b2 = model.bake_colors(sh, F, model.appearance_from(l_s, l_b, sky_cubemap=c2))
        assert (not torch.allclose(b1, b2)) == sees_sky
    assert off(photo, sky, static).l_sf.shape == (1, SMALL.embedding_dim)


def test_no_feature_switch():
    m = small(gaussian_features=False)
    means, sh, F = gaussians(m)
    assert F is None and m.feature_dim == 0
    assert m.appearance_mlp.gaussian_in.in_features == 3
    assert m.bake_colors(sh, None, m(*inputs())).shape == sh.shape
    with pytest.raises(ValueError, match="features"):
        m.bake_colors(sh, torch.zeros(50, 3), m(*inputs()))


@pytest.mark.parametrize("ablation", ["full", "no_sky_module", "no_implicit_cubemap", "no_fine_sky_encoder", "no_feature",
                                      "masks only", "masks only, no sky"])
def test_gradients_reach_every_parameter(ablation):
    from warpsky.losses import total_variation

    masks_only = {"masks only": {"appearance_model": False},
                  "masks only, no sky": {"appearance_model": False, "sky_module": False}}
    if ablation in masks_only:
        cfg = dataclasses.replace(SMALL, **masks_only[ablation])
    else:
        cfg = with_ablation(RunConfig(model=SMALL), ablation).model
    torch.manual_seed(0)
    m = SkyAwareModel(cfg)
    a = m(*inputs())
    means, sh, F = gaussians(m)
    loss = m.bake_colors(sh, F, a).square().sum()
    if a.sky_cubemap is not None:
        loss = loss + m.sky_colors(torch.randn(64, 3), a).sum()
        if m.sky.implicit is not None:
            loss = loss + total_variation(m.sky.implicit)
    else:  # the learned background replaces the sky in the composed image
        rgb, alpha = torch.rand(4, 5, 3), torch.rand(4, 5, 1)
        loss = loss + compose_sky(rgb, alpha, a.background[0].expand_as(rgb)).sum()
    loss.backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None or p.grad.abs().max() == 0]
    assert missing == []


def test_bad_model_inputs_raise():
    m = small()
    photo, sky, static = inputs()
    with pytest.raises(ValueError, match="photo"):
        m(photo[:, :2], sky, static)
    with pytest.raises(ValueError, match="sky_mask"):
        m(photo, sky[..., :5], static)
    with pytest.raises(ValueError, match="static_mask"):
        m(photo, sky, static[0])
    l_s, l_b = m.encode(photo, sky, static)
    nan = torch.full((1, 6, 3, 8, 8), float("nan"))
    with pytest.raises(ValueError, match="sky_cubemap"):
        m.appearance_from(l_s, l_b, sky_cubemap=nan)
    with pytest.raises(ValueError, match="sky_cubemap"):
        m.appearance_from(l_s, l_b, sky_cubemap=torch.zeros(1, 6, 3, 8))
    with pytest.raises(ValueError, match="l_s"):
        m.sky(torch.zeros(1, 5))
    with pytest.raises(ValueError, match="means"):
        m.init_features(torch.zeros(4, 2))


def test_photo_encoder_units_cannot_die():
    """Every convolution's pre-activation pushed far below zero (what training did to a whole
    building encoder with plain ReLUs, so that every photo got the same embedding): the embedding
    still depends on the photo, and the photo still gets a gradient."""
    from warpsky.models.encoders import PhotoEncoder

    enc = PhotoEncoder(embedding_dim=8, input_size=32, channels=(8, 8))
    with torch.no_grad():
        for m in enc.features:
            if isinstance(m, torch.nn.Conv2d):
                m.bias.fill_(-100.0)
    g = torch.Generator().manual_seed(0)
    photo = torch.rand(2, 3, 24, 32, generator=g, requires_grad=True)
    mask = torch.ones(2, 1, 24, 32)
    out = enc(photo, mask)
    assert float((out[0] - out[1]).detach().abs().max()) > 1e-4
    out.sum().backward()
    assert float(photo.grad.abs().max()) > 0.0


def test_sky_gain_is_the_ratio_of_masked_means_shrunk_and_clamped():
    from warpsky.models import GAIN_HALF_PIXELS, GAIN_RANGE, sky_gain

    h, w = 16, 16
    predicted = torch.full((1, h, w, 3), 0.4)
    photo = predicted * torch.tensor([1.5, 1.0, 0.5])
    mask = torch.zeros(1, h, w)
    mask[:, :8] = 1  # 128 sky pixels
    trust = 128 / (128 + GAIN_HALF_PIXELS)
    photo[:, 8:] = 0.9  # pixels outside the mask do not count
    torch.testing.assert_close(sky_gain(photo, predicted, mask), 1 + trust * torch.tensor([[0.5, 0.0, -0.5]]))
    assert torch.equal(sky_gain(photo, predicted, torch.zeros(1, h, w)), torch.ones(1, 3))
    huge = sky_gain(photo * 0 + 1.0, predicted * 0 + 1e-3, torch.ones(1, h, w))
    assert torch.equal(huge, torch.full((1, 3), GAIN_RANGE[1]))


def test_sky_level_error_is_the_squared_log_gain_before_shrink_and_clamp():
    from warpsky.models import GAIN_HALF_PIXELS, sky_level_error

    h, w = 16, 16
    predicted = torch.full((1, h, w, 3), 0.4, dtype=torch.float64)
    photo = predicted * torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64)
    mask = torch.zeros(1, h, w, dtype=torch.float64)
    mask[:, :8] = 1  # 128 sky pixels
    photo[:, 8:] = 0.9  # pixels outside the mask do not count
    trust = 128 / (128 + GAIN_HALF_PIXELS)
    want = trust * (2 * math.log(2.0) ** 2) / 3
    assert sky_level_error(photo, predicted, mask).item() == pytest.approx(want, rel=1e-12)
    assert sky_level_error(photo, photo, mask).item() == 0.0
    assert sky_level_error(photo, predicted, torch.zeros_like(mask)).item() == 0.0
    # a black sky (the saturated sigmoid) gives a large, finite error and a finite gradient
    black = torch.zeros_like(predicted, requires_grad=True)
    err = sky_level_error(photo, black, mask)
    err.backward()
    assert math.isfinite(err.item()) and err.item() > 10 and torch.isfinite(black.grad).all()


def test_sky_level_error_pulls_a_collapsed_sky_back_up():
    """The collapse seen on the statue: the sky MLP's sigmoid saturated at 0 (texels of 1e-5 to
    1e-10). The photometric terms see the gained sky, whose gain is clamped, and pass no useful
    gradient there; the level error's gradient on the sigmoid's input must still raise the sky."""
    from warpsky.models import LEVEL_FLOOR, sky_level_error

    h, w = 8, 8
    photo = torch.full((1, h, w, 3), 0.5, dtype=torch.float64)
    mask = torch.ones(1, h, w, dtype=torch.float64)
    for logit in (-10.0, -20.0):  # sky values 4.5e-5 and 2e-9, below LEVEL_FLOOR
        x = torch.full((1, h, w, 3), logit, dtype=torch.float64, requires_grad=True)
        sky = torch.sigmoid(x)
        assert float(sky.detach().max()) < LEVEL_FLOOR
        sky_level_error(photo, sky, mask).backward()
        assert (x.grad < 0).all(), logit  # descent raises the logit: the sky brightens
    # above the floor the error is exactly the squared log ratio
    torch.testing.assert_close(sky_level_error(photo, photo * 0 + 2 * LEVEL_FLOOR, mask),
                               torch.tensor([64 / (64 + 64) * math.log(0.5 / (2 * LEVEL_FLOOR)) ** 2], dtype=torch.float64))


def test_floored_log_is_log_above_the_floor_and_its_tangent_below():
    """Values and gradients of the floored log against its definition, on both sides of the floor
    and at it (where the gradient is 1 / LEVEL_FLOOR, the log's, not the sum of both branches)."""
    from warpsky.ops.sky_match import LEVEL_FLOOR, floored_log

    x = torch.tensor([1e-12, 0.3 * LEVEL_FLOOR, LEVEL_FLOOR, 1.001 * LEVEL_FLOOR, 0.02, 0.7, 3.0],
                     dtype=torch.float64, requires_grad=True)
    y = floored_log(x)
    (grad,) = torch.autograd.grad(y.sum(), x)
    xd = x.detach()
    want = torch.where(xd >= LEVEL_FLOOR, xd.clamp_min(LEVEL_FLOOR).log(),
                       math.log(LEVEL_FLOOR) + (xd - LEVEL_FLOOR) / LEVEL_FLOOR)
    torch.testing.assert_close(y.detach(), want, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(grad, torch.where(xd >= LEVEL_FLOOR, 1 / xd, torch.full_like(xd, 1 / LEVEL_FLOOR)),
                               rtol=1e-14, atol=0.0)


def test_sky_level_error_gradient_matches_finite_differences():
    from warpsky.models import sky_level_error

    g = torch.Generator().manual_seed(3)
    photo = torch.rand(2, 5, 6, 3, generator=g, dtype=torch.float64) * 0.8 + 0.1
    predicted = (torch.rand(2, 5, 6, 3, generator=g, dtype=torch.float64) * 0.8 + 0.1).requires_grad_(True)
    mask = (torch.rand(2, 5, 6, generator=g) > 0.4).to(torch.float64)
    assert torch.autograd.gradcheck(lambda p: sky_level_error(photo, p, mask), (predicted,))


def camera_rays(h, w):
    from warpsky.models import pixel_ray_directions

    K = torch.tensor([[20.0, 0, w / 2], [0, 20.0, h / 2], [0, 0, 1]])
    return pixel_ray_directions(torch.eye(4), K, w, h)


def test_sky_colour_match_gives_the_photos_sky_mean_along_its_rays():
    from warpsky.models import GAIN_HALF_PIXELS

    m = small()
    photo, sky, static = inputs(h=20, w=30)
    rays = camera_rays(20, 30)[None]
    matched = m(photo, sky, static, sky_rays=rays)
    plain = m(photo, sky, static)
    assert plain.sky_gain is None and matched.sky_gain.shape == (1, 3)
    keep = sky[0, 0].bool()
    before = m.sky_colors(rays[0], plain)[keep].mean(0)
    after = m.sky_colors(rays[0], matched)[keep].mean(0)
    target = photo[0].permute(1, 2, 0)[keep].mean(0)
    n = float(keep.sum())
    torch.testing.assert_close(after, before + n / (n + GAIN_HALF_PIXELS) * (target - before), rtol=1e-4, atol=1e-5)
    # the gain is applied to the cubemap itself, which the fine sky encoder reads
    torch.testing.assert_close(matched.sky_cubemap, plain.sky_cubemap * matched.sky_gain[:, None, :, None, None])
    assert not torch.allclose(matched.l_sf, plain.l_sf)
    # the level error is that of the raw sky along the rays, in the autograd graph of the sky MLP
    from warpsky.models import sky_level_error
    raw = m.sky_colors(rays[0], plain)[None]
    torch.testing.assert_close(matched.sky_level, sky_level_error(photo.permute(0, 2, 3, 1), raw, sky[:, 0]))
    assert plain.sky_level is None and matched.sky_level.requires_grad
    off = small(sky_colour_match=False)(photo, sky, static, sky_rays=rays)
    assert off.sky_gain is None and off.sky_level is None and torch.equal(off.sky_cubemap, plain.sky_cubemap)
    with pytest.raises(ValueError, match="sky_rays must be"):
        m(photo, sky, static, sky_rays=rays[:, :5])


def test_sky_colour_match_of_a_window_keeps_the_sky_of_the_whole_view():
    """Photos that are columns of their views (sky_rays of the whole view, ``columns``): the
    match (gain, level) is that of the window's photo against the sky along the window's rays,
    and ``sky_seen`` is the gained sky along every ray of the view (the gained cubemap's lookup,
    to float rounding), differentiable in the sky MLP; rays of the wrong width are refused."""
    m = small()
    photo, sky, static = inputs(h=20, w=30)
    rays = camera_rays(20, 30)[None]
    cols = slice(7, 19)
    window = m(photo[..., cols], sky[..., cols], static[..., cols], sky_rays=rays, columns=cols)
    alone = m(photo[..., cols], sky[..., cols], static[..., cols], sky_rays=rays[:, :, cols])
    torch.testing.assert_close(window.sky_gain, alone.sky_gain, rtol=0, atol=0)
    torch.testing.assert_close(window.sky_level, alone.sky_level, rtol=0, atol=0)
    assert alone.sky_seen.shape == (1, 20, 12, 3) and window.sky_seen.shape == (1, 20, 30, 3)
    torch.testing.assert_close(window.sky_seen[0], m.sky_colors(rays[0], window), rtol=1e-6, atol=1e-6)
    assert window.sky_seen.requires_grad
    assert m(photo, sky, static).sky_seen is None
    with pytest.raises(ValueError, match="sky_rays must be"):
        m(photo[..., cols], sky[..., cols], static[..., cols], sky_rays=rays[:, :, :15], columns=cols)


def test_affine_colors_move_every_rendered_colour_by_gain_and_offset():
    from warpsky.models.appearance import affine_colors

    g = torch.Generator().manual_seed(3)
    sh = 0.2 * torch.randn(10, 9, 3, generator=g)
    gain, offset = torch.tensor([0.8, 1.0, 1.3]), torch.tensor([0.1, -0.05, 0.0])
    out = affine_colors(sh, gain, offset)
    assert out.shape == sh.shape
    # the colour along any direction d: SH_C0 dc + (higher bands . Y(d)) + 0.5, linear in the SH
    higher = torch.randn(8, generator=g)
    colour = lambda s: SH_C0 * s[:, 0] + (s[:, 1:] * higher[None, :, None]).sum(1) + 0.5  # noqa: E731
    torch.testing.assert_close(colour(out), gain * colour(sh) + offset)
    torch.testing.assert_close(affine_colors(sh[:, 0], gain, offset), gain * sh[:, 0] + offset)  # colours [N, 3]


def test_colour_fit_recovers_the_colour_map_on_the_static_pixels_only():
    from warpsky.models import FIT_GAIN_RANGE, FIT_RIDGE, colour_fit

    h, w = 64, 64
    g = torch.Generator().manual_seed(4)
    alpha = 0.3 + 0.7 * torch.rand(1, h, w, 1, generator=g)  # partly see-through Gaussians
    rgb = alpha * torch.rand(1, h, w, 3, generator=g)  # premultiplied
    behind = (1 - alpha) * torch.rand(1, h, w, 3, generator=g)
    gain, offset = torch.tensor([[0.8, 1.0, 1.5]]), torch.tensor([[0.1, 0.0, -0.2]])
    photo = gain * rgb + offset * alpha + behind  # every Gaussian colour c -> gain c + offset
    static = torch.zeros(1, h, w)
    static[:, :, :32] = 1  # 2,048 static pixels
    photo[:, :, 32:] = torch.rand(1, h, 32, 3, generator=g)  # the others do not count
    fit = colour_fit(photo, rgb, alpha, behind, static)
    # the ridge's pull is small against 2,048 pixels; by hand, the normal equations of each channel
    keep = static[0].bool()
    r, a, y = rgb[0][keep], alpha[0][keep].expand(-1, 3), (photo - behind)[0][keep]
    for c in range(3):
        A = torch.tensor([[(r[:, c] ** 2).sum() + FIT_RIDGE, (r[:, c] * a[:, c]).sum()],
                          [(r[:, c] * a[:, c]).sum(), (a[:, c] ** 2).sum() + FIT_RIDGE]], dtype=torch.float64)
        rhs = torch.tensor([(r[:, c] * y[:, c]).sum() + FIT_RIDGE, (a[:, c] * y[:, c]).sum()], dtype=torch.float64)
        expected = torch.linalg.solve(A, rhs)
        torch.testing.assert_close(torch.stack([fit[0][0, c], fit[1][0, c]]).double(), expected, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(fit[0], gain, rtol=0, atol=0.02)
    torch.testing.assert_close(fit[1], offset, rtol=0, atol=0.02)
    # no static pixels: the identity; a flat render: the gain stays within its range
    none = colour_fit(photo, rgb, alpha, behind, torch.zeros(1, h, w))
    torch.testing.assert_close(none[0], torch.ones(1, 3))
    torch.testing.assert_close(none[1], torch.zeros(1, 3))
    steep = colour_fit(photo * 10, rgb * 0 + 0.5 * alpha, alpha, behind, static)[0]
    assert (steep <= FIT_GAIN_RANGE[1]).all() and (steep >= FIT_GAIN_RANGE[0]).all()
