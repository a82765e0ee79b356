"""The fused per-pixel loss terms (warpsky.ops.pixel_losses, one Warp kernel each way) against
the torch formulation the loss had before them (written out here in float64), finite
differences and hand-computed values, on every device; and sky_aware_loss against the same
formulation end to end."""

import math

import pytest
import torch
from kornia.metrics import ssim as kornia_ssim

from warpsky.config import LossConfig
from warpsky.losses import sky_aware_loss
from warpsky.ops.pixel_losses import pixel_losses


def as_weights(mask: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """``mask`` [..., H, W] or [..., H, W, 1] as weights [..., H, W, 1] in ``image``'s dtype."""
    return (mask.unsqueeze(-1) if mask.shape == image.shape[:-1] else mask).to(image.dtype)


def twin(pred, target, transient, alpha, sky, mask_transient=True, static_term=True, eps=1e-6):
    """The torch formulation of warpsky.losses before the fused kernels (masked_l1, the filled
    image of masked_dssim, sky_opacity_loss, static_opacity_loss and the masks of
    sky_aware_loss), in the dtype of ``pred``: (filled, keep, l1, sky, static, 3 sum keep)."""
    keep = 1.0 - as_weights(transient, pred) if mask_transient else torch.ones_like(pred[..., :1])
    keep_weight = (keep.sum() * 3).clamp_min(1e-12)
    l1 = (keep * (pred - target).abs()).sum() / keep_weight
    filled = keep * pred + (1.0 - keep) * target
    zero = pred.new_zeros(())
    if alpha is None:
        return filled, keep, l1, zero, zero, keep_weight
    w = as_weights(sky, alpha)
    sky_ce = -torch.log((1.0 - alpha) + eps * alpha)
    sky_mean = (w * sky_ce).sum() / w.sum().clamp_min(1e-12)
    if not static_term:
        return filled, keep, l1, sky_mean, zero, keep_weight
    static = (1.0 - as_weights(transient, alpha)) * (1.0 - as_weights(sky, alpha))
    static_ce = -torch.log(eps + (1.0 - eps) * alpha)
    return filled, keep, l1, sky_mean, (static * static_ce).sum() / static.sum().clamp_min(1e-12), keep_weight


def fused(*args, **kwargs):
    r = pixel_losses(*args, **kwargs)
    return r.filled, r.keep, r.l1, r.sky_opacity, r.static_opacity, r.keep_weight


def inputs(h=12, w=16, case="partial", seed=0):
    """float64 pred, target [h, w, 3], alpha [h, w, 1] (exactly 0 and 1 on some pixels), transient
    and sky masks [h, w] for the mask ``case``: "partial" (some of each, a fractional weight
    too), "empty" (no transient or sky pixel) or "full" (every pixel transient and sky). Some
    pixels have pred equal to the target, some far from it."""
    g = torch.Generator().manual_seed(seed)
    # every value representable in float32: both sides see the same inputs
    target = torch.rand(h, w, 3, generator=g, dtype=torch.float64).float().double()
    pred = (target + 0.2 * torch.randn(h, w, 3, generator=g, dtype=torch.float64)).float().double()
    pred[0, :4] = target[0, :4]  # |pred - target| = 0: torch's abs gives the subgradient 0
    pred[1, :3] = target[1, :3] + 50.0  # far from the photo
    pred[2, :3] = target[2, :3] - 50.0
    alpha = torch.rand(h, w, 1, generator=g, dtype=torch.float64).float().double()
    alpha[3, :3], alpha[4, :3] = 0.0, 1.0
    if case == "partial":
        transient = (torch.rand(h, w, generator=g) < 0.25).double()
        transient[5, 5] = 0.5  # a soft mask weight
        sky = (torch.rand(h, w, generator=g) < 0.4).double() * (1 - transient)
        sky[3, :2] = sky[4, :2] = 1.0  # sky pixels at O = 0 and O = 1
        transient[3, :2] = transient[4, :2] = 0.0
    else:
        transient = torch.full((h, w), 0.0 if case == "empty" else 1.0, dtype=torch.float64)
        sky = transient.clone()
    return pred, target, alpha, transient, sky


def cotangents(shape, seed=1):
    """Random float64 cotangents of an image of ``shape`` and of the three means."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(shape, generator=g, dtype=torch.float64), torch.randn(3, generator=g, dtype=torch.float64)


def check_against_twin(device, pred, target, alpha, transient, sky, **flags):
    """Values and gradients (random cotangents of filled and the three means) of the fused terms
    on ``device`` in float32 against the float64 twin: within float32 rounding, every output."""
    v_filled, v_means = cotangents(pred.shape)
    p64 = pred.clone().requires_grad_()
    a64 = alpha.clone().requires_grad_() if alpha is not None else None
    want = twin(p64, target, transient, a64, sky, **flags)
    (want[0] * v_filled).sum().add_((torch.stack(want[2:5]) * v_means).sum()).backward()
    f32 = lambda t: t.float().to(device) if t is not None else None  # noqa: E731
    p32 = f32(pred).requires_grad_()
    a32 = f32(alpha).requires_grad_() if alpha is not None else None
    got = fused(p32, f32(target), f32(transient), a32, f32(sky), **flags)
    ((got[0] * f32(v_filled)).sum() + (torch.stack(got[2:5]) * f32(v_means)).sum()).backward()
    for name, g, w in zip(["filled", "keep", "l1", "sky", "static", "keep_weight"], got, want):
        assert g.shape == w.shape and g.dtype == torch.float32 and g.device == device, name
        torch.testing.assert_close(g.detach().cpu().double(), w.detach(), rtol=2e-6, atol=1e-6, msg=name)
    torch.testing.assert_close(p32.grad.cpu().double(), p64.grad, rtol=1e-5, atol=1e-6)
    if alpha is not None:
        # d/dO reaches (1 - eps) / eps = 1e6 at O = 1: float32 rounding relative to the largest
        scale = a64.grad.abs().max().clamp_min(1.0)
        torch.testing.assert_close(a32.grad.cpu().double() / scale, a64.grad / scale, rtol=0, atol=1e-6)
    return p64.grad, a64.grad if alpha is not None else None


@pytest.mark.parametrize("case", ["partial", "empty", "full"])
@pytest.mark.parametrize("mask_transient, static_term", [(True, True), (True, False), (False, True)])
def test_terms_and_gradients_match_the_float64_twin(device, case, mask_transient, static_term):
    """Masks empty, full and partial, the photometric mask and the static half on and off, O
    exactly 0 and 1, pred equal to and far from the target."""
    pred, target, alpha, transient, sky = inputs(case=case)
    v_pred, v_alpha = check_against_twin(device, pred, target, alpha, transient, sky, mask_transient=mask_transient,
                                         static_term=static_term)
    assert (v_pred.abs().amax(-1) > 0).equal(1 - transient > 0 if mask_transient else torch.ones(12, 16).bool())
    if case == "empty":  # no sky and no transient pixel: only the static half pulls O
        assert (v_alpha != 0).any() == static_term


def test_without_opacity_terms_and_masks(device):
    """No alpha and no sky (the sky module off): both opacity means 0; no transient mask and
    mask_transient off (the plain baseline): every pixel supervises."""
    pred, target, _, transient, _ = inputs(seed=3)
    check_against_twin(device, pred, target, None, transient, None, static_term=False)
    check_against_twin(device, pred, target, None, None, None, mask_transient=False, static_term=False)


def test_leading_dimensions_are_one_mean(device):
    """Images [B, H, W, 3] give the means over all B H W pixels (and masks [B, H, W, 1] work)."""
    a, b = inputs(8, 9, seed=4), inputs(8, 9, seed=5)
    pred, target, alpha, transient, sky = (torch.stack([x, y]) for x, y in zip(a, b))
    check_against_twin(device, pred, target, alpha, transient[..., None], sky)


def test_gradient_matches_finite_differences(device):
    """Central differences of the kernel itself (float32) on pred and O at kept and transient
    pixels, sky and static ones, away from |pred - target| = 0 (the L1's kink)."""
    pred, target, alpha, transient, sky = (x.float().to(device) for x in inputs(seed=6))
    alpha = alpha.clamp(0.05, 0.95)  # finite differences need room on both sides
    v_filled, v_means = (x.float().to(device) for x in cotangents((12, 16, 3), seed=7))

    def loss(p, a):
        r = pixel_losses(p, target, transient, a, sky, eps=1e-3)
        return (r.filled * v_filled).sum() + v_means @ torch.stack([r.l1, r.sky_opacity, r.static_opacity])

    p, a = pred.clone().requires_grad_(), alpha.clone().requires_grad_()
    loss(p, a).backward()
    step = 1e-2
    tr, sk = transient.cpu(), sky.cpu()
    pixels = [(i, j) for i in range(3, 12) for j in range(16)]
    picked = [next(q for q in pixels if tr[q] == 1), next(q for q in pixels if sk[q] == 1),
              next(q for q in pixels if tr[q] == 0 and sk[q] == 0), (5, 5)]  # transient, sky, static, soft
    for i, j in picked:
        for c in range(3):
            if abs(float(pred[i, j, c] - target[i, j, c])) < 2 * step:
                continue
            up, down = pred.clone(), pred.clone()
            up[i, j, c] += step
            down[i, j, c] -= step
            fd = float(loss(up, alpha) - loss(down, alpha)) / (2 * step)
            assert abs(float(p.grad[i, j, c]) - fd) < 1e-3 * max(1.0, abs(fd)), (i, j, c)
        up, down = alpha.clone(), alpha.clone()
        up[i, j, 0] += step
        down[i, j, 0] -= step
        fd = float(loss(pred, up) - loss(pred, down)) / (2 * step)
        assert abs(float(a.grad[i, j, 0]) - fd) < 2e-3 * max(1.0, abs(fd)), (i, j)
        assert (a.grad[i, j, 0] != 0) == (sk[i, j] > 0 or tr[i, j] < 1)


def test_twin_gradcheck():
    """The float64 twin's gradients (plain torch autograd) by torch.autograd.gradcheck, off the
    L1's kink."""
    pred, target, alpha, transient, sky = inputs(6, 7, seed=8)
    pred = target + 0.1 + 0.05 * torch.rand(6, 7, 3, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    alpha = alpha.clamp(0.05, 0.95).requires_grad_()
    pred.requires_grad_()

    def f(p, a):
        filled, _, l1, s, st, _ = twin(p, target, transient, a, sky)
        return filled, l1, s, st

    assert torch.autograd.gradcheck(f, (pred, alpha), eps=1e-6, atol=1e-7)


def test_hand_computed_values(device):
    """Masked L1 ignores transient pixels (and is 0 for an empty mask); the opacity terms at O =
    0, 1 and 0.5; the sky term's gradient pushes O down."""
    z = torch.zeros(2, 2, 3, device=device)
    pred = z.clone()
    pred[0, 0] = 0.3  # kept: 0.9 over three channels
    pred[1, 0] = 5.0  # transient
    pred[1, 1, 0] = 0.1  # kept: 0.1
    transient = torch.tensor([[False, False], [True, False]], device=device)
    assert pixel_losses(pred, z, transient).l1.item() == pytest.approx(1.0 / 9.0, rel=1e-6)
    assert pixel_losses(pred, z, torch.ones(2, 2, device=device)).l1.item() == 0.0
    eps, none = 1e-6, torch.zeros(2, 2, device=device)
    sky = torch.tensor([[1.0, 1.0], [0.0, 0.0]], device=device)  # the other half is static

    def opacity(values):
        alpha = torch.tensor(values, device=device).reshape(2, 2, 1).requires_grad_()
        r = pixel_losses(z, z, none, alpha, sky, eps=eps)
        return r.sky_opacity, r.static_opacity, alpha

    s, st, _ = opacity([0.0, 0.0, 1.0, 1.0])
    assert s.item() == 0.0 and st.item() == 0.0
    s, st, _ = opacity([1.0, 1.0, 0.0, 0.0])
    assert s.item() == pytest.approx(-math.log(eps), rel=1e-6) and st.item() == pytest.approx(-math.log(eps), rel=1e-6)
    s, st, alpha = opacity([0.5, 0.0, 0.5, 1.0])
    assert s.item() == pytest.approx(-math.log(1 - (1 - eps) * 0.5) / 2, rel=1e-6)
    assert st.item() == pytest.approx(-math.log(eps + (1 - eps) * 0.5) / 2, rel=1e-6)
    s.backward()
    # d/dO of -log(1 - (1 - eps) O) / 2 on the two sky pixels, 0 on the static ones
    want = [(1 - eps) / (1 - (1 - eps) * 0.5) / 2, (1 - eps) / 2, 0.0, 0.0]
    torch.testing.assert_close(alpha.grad.flatten().cpu(), torch.tensor(want), rtol=1e-6, atol=0)


def test_target_and_masks_get_no_gradient(device):
    pred, target, alpha, transient, sky = (x.float().to(device).requires_grad_() for x in inputs(seed=10))
    r = pixel_losses(pred, target, transient, alpha, sky)
    assert not r.keep.requires_grad and not r.keep_weight.requires_grad
    (r.filled.sum() + r.l1 + r.sky_opacity + r.static_opacity).backward()
    assert target.grad is None and transient.grad is None and sky.grad is None
    assert pred.grad is not None and alpha.grad is not None


@pytest.mark.parametrize("kwargs, match", [
    (dict(target=torch.zeros(4, 5, 3)), "both be"),
    (dict(pred=torch.zeros(4, 4, 3, dtype=torch.float64), target=torch.zeros(4, 4, 3, dtype=torch.float64)),
     "float32"),
    (dict(transient=torch.zeros(4, 5)), "transient"),
    (dict(transient=None), "transient"),
    (dict(sky=None), "together"),
    (dict(alpha=torch.zeros(4, 4, 3)), "alpha"),
])
def test_bad_input_is_named(kwargs, match):
    args = dict(pred=torch.zeros(4, 4, 3), target=torch.zeros(4, 4, 3), transient=torch.zeros(4, 4),
                alpha=torch.zeros(4, 4, 1), sky=torch.zeros(4, 4))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pixel_losses(args.pop("pred"), args.pop("target"), args.pop("transient"), **args)


def sky_aware_twin(pred, target, alpha, transient, sky, cfg, sky_module):
    """sky_aware_loss's photometric and opacity terms and their weighted total as the loss
    computed them before the fused kernels (kornia's SSIM map; float64)."""
    filled, keep, l1, s, st, keep_weight = twin(pred, target, transient, alpha if sky_module else None,
                                                sky if sky_module else None, cfg.pseudo_masks, cfg.opaque_static,
                                                cfg.opacity_eps)
    bchw = lambda x: x.permute(2, 0, 1)[None]  # noqa: E731
    ssim = kornia_ssim(bchw(filled), bchw(target), cfg.ssim_window, max_val=1.0, eps=0.0)
    terms = {"l1": l1, "dssim": 1.0 - (bchw(keep) * ssim).sum() / keep_weight}
    if sky_module:
        terms["opacity"] = s
        if cfg.opaque_static:
            terms["opaque"] = st
    weights = {"l1": cfg.lambda_l1, "dssim": cfg.lambda_ssim, "opacity": cfg.lambda_opacity,
               "opaque": cfg.lambda_opaque}
    terms["total"] = sum(weights[k] * terms[k] for k in list(terms))
    return terms


@pytest.mark.parametrize("cfg, sky_module", [
    (LossConfig(tv=False), True),
    (LossConfig(tv=False, opaque_static=False), True),
    (LossConfig(tv=False, pseudo_masks=False), True),
    (LossConfig(tv=False), False),
])
def test_sky_aware_loss_matches_the_former_formulation(device, cfg, sky_module):
    """Every term, the total and the gradients w.r.t. the composed image and O, on every device
    (the CPU's SSIM is kornia's, CUDA's the fused map), against the float64 formulation."""
    pred, target, alpha, transient, sky = inputs(seed=11)
    p64, a64 = pred.clone().requires_grad_(), alpha.clone().requires_grad_()
    want = sky_aware_twin(p64, target, a64, transient, sky, cfg, sky_module)
    want["total"].backward()
    p32, a32 = pred.float().to(device).requires_grad_(), alpha.float().to(device).requires_grad_()
    got = sky_aware_loss(p32, target.float().to(device), a32, transient.float().to(device), sky.float().to(device),
                         None, None, None, cfg, sky_module=sky_module)
    assert set(got) == set(want)
    for k in want:
        assert abs(float(got[k].detach()) - float(want[k].detach())) < 1e-5 * max(1.0, abs(float(want[k].detach()))), k
    got["total"].backward()
    assert (p32.grad.cpu().double() - p64.grad).abs().max() < 1e-5 * p64.grad.abs().max()
    if sky_module:
        assert (a32.grad.cpu().double() - a64.grad).abs().max() < 1e-5 * a64.grad.abs().max()
    else:
        assert a32.grad is None


def test_terms_in_no_loss_give_the_same_gradient_as_zero_weights(device):
    """Backward with only the L1 in the loss (the opacity means get no cotangent: the shared
    zero stands in for it) gives the gradients of the loss that weights those means by 0."""
    pred, target, alpha, transient, sky = (t.float().to(device) for t in inputs(seed=5))
    grads = []
    for weights in ((1.0, None, None), (1.0, 0.0, 0.0)):
        p, a = pred.clone().requires_grad_(), alpha.clone().requires_grad_()
        r = pixel_losses(p, target, transient, a, sky)
        sum(w * m for w, m in zip(weights, (r.l1, r.sky_opacity, r.static_opacity)) if w is not None).backward()
        grads.append((p.grad, a.grad))
    assert grads[0][1] is not None and torch.equal(grads[0][1], grads[1][1])
    assert float(grads[0][0].abs().sum()) > 0 and torch.equal(grads[0][0], grads[1][0])
