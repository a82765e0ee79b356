"""The sky colour match's terms from its sums (warpsky.ops.sky_match: one Warp kernel each way)
against their torch twin in float64, finite differences and hand-computed values, on every
device; and the model's sky_match in float32 against float64 end to end."""

import math

import pytest
import torch

from warpsky.ops.sky_match import GAIN_HALF_PIXELS, GAIN_RANGE, LEVEL_FLOOR, match_terms, match_terms_torch


def cases() -> tuple[torch.Tensor, torch.Tensor]:
    """Sums [7, 2, 3] and counts [7, 1] (float64) of seven images: an ordinary sky, no sky pixels,
    one pixel, a sky far darker than the photo (the gain clamped at its top), far brighter (at its
    bottom: it needs a trust over 7/8, over 448 pixels), means below the floor on one side and on
    both, and a photo channel of 0."""
    g = torch.Generator().manual_seed(0)
    n = torch.tensor([[500.0], [0.0], [1.0], [300.0], [3000.0], [200.0], [40.0]], dtype=torch.float64)
    means = torch.rand(7, 2, 3, generator=g, dtype=torch.float64) * 0.8 + 0.1
    means[3, 1] *= 1e-3  # the neural sky much darker: ratio over 8
    means[4, 0] *= 1e-3  # much brighter: ratio under 1/8
    means[5, 1] = torch.tensor([0.3, 2.0, 0.7]) * LEVEL_FLOOR  # below and above the floor
    means[6] = torch.tensor([[0.0, 0.5, 0.2], [0.2 * LEVEL_FLOOR, 0.4, 0.6]])  # photo 0, sky below the floor
    return means * n.clamp_min(1.0)[..., None], n


def test_terms_and_gradient_match_the_float64_twin(device):
    sums, n = cases()
    v_level = torch.linspace(-1.0, 2.0, 7, dtype=torch.float64)
    out = []
    for s, c in ((sums.float().to(device), n.float().to(device)), (sums, n)):
        s = s.clone().requires_grad_(True)
        gain, level = (match_terms if s.dtype == torch.float32 else match_terms_torch)(s, c)
        (level * v_level.to(s)).sum().backward()
        out.append((gain.detach().double().cpu(), level.detach().double().cpu(), s.grad.double().cpu()))
    (gain, level, grad), (ref_gain, ref_level, ref_grad) = out
    torch.testing.assert_close(gain, ref_gain, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(level, ref_level, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(grad, ref_grad, rtol=1e-4, atol=1e-6 * float(ref_grad.abs().max()))
    assert gain[3].max() == GAIN_RANGE[1] and gain[4].min() == GAIN_RANGE[0]
    assert torch.equal(gain[1], torch.ones(3, dtype=torch.float64)) and float(level[1]) == 0.0  # no sky: no match


def test_hand_computed_values(device):
    """One image of 64 sky pixels (trust 1/2), photo means (0.4, 0.2, 0.1), sky means (0.2, 0.2,
    0.4): gain 1 + (ratio - 1) / 2, level (ln 2^2 + 0 + ln(1/4)^2) / 3 / 2."""
    n = torch.tensor([[64.0]], device=device)
    sums = 64 * torch.tensor([[[0.4, 0.2, 0.1], [0.2, 0.2, 0.4]]], device=device)
    gain, level = match_terms(sums, n)
    torch.testing.assert_close(gain.cpu(), torch.tensor([[1.5, 1.0, 0.625]]))
    torch.testing.assert_close(level.cpu(), torch.tensor([(math.log(2) ** 2 + math.log(4) ** 2) / 6]))
    assert GAIN_HALF_PIXELS == 64.0


def test_gradient_matches_finite_differences(device):
    """Central differences of the kernel itself (float32) on each sky sum of an ordinary image, one
    with a channel below the floor and one with none of its sums near a kink."""
    sums, n = cases()
    pick = [0, 5, 6]
    s32, n32 = sums[pick].float().to(device), n[pick].float().to(device)
    x = s32.clone().requires_grad_(True)
    match_terms(x, n32)[1].sum().backward()
    for b in range(3):
        for c in range(3):
            step = 1e-3 * max(float(s32[b, 1, c]), float(n32[b, 0]) * LEVEL_FLOOR)
            up, down = s32.clone(), s32.clone()
            up[b, 1, c] += step
            down[b, 1, c] -= step
            # image b's own level (a sum with the others' would round at their larger size)
            fd = float(match_terms(up, n32)[1][b] - match_terms(down, n32)[1][b]) / (2 * step)
            assert abs(float(x.grad[b, 1, c]) - fd) < 2e-3 * max(1e-3, abs(fd)), (b, c, float(x.grad[b, 1, c]), fd)


def test_twin_gradcheck():
    """The float64 twin's gradient (plain torch autograd) by torch.autograd.gradcheck, away from
    the floor's kink."""
    sums, n = cases()
    pick = [0, 2, 3, 5]
    s = sums[pick].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: match_terms_torch(x, n[pick])[1], (s,), eps=1e-7, atol=1e-6)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"sums must be \[B, 2, 3\] and n \[B, 1\]"):
        match_terms(torch.zeros(1, 3, 2), torch.zeros(1, 1))
    with pytest.raises(ValueError, match=r"sums must be \[B, 2, 3\] and n \[B, 1\]"):
        match_terms(torch.zeros(2, 2, 3), torch.zeros(2))


def test_the_model_sky_match_in_float32_is_its_float64(device):
    """models.sky_match on a photo and a sky [1, H, W, 3] with a sky mask: float32 (the kernels) and
    float64 (the twin) give the same gain, level and gradient on the sky."""
    from warpsky.models import sky_match

    g = torch.Generator().manual_seed(1)
    photo = torch.rand(1, 9, 11, 3, generator=g, dtype=torch.float64)
    sky = torch.rand(1, 9, 11, 3, generator=g, dtype=torch.float64) * 0.5
    mask = torch.rand(1, 9, 11, generator=g) > 0.4
    out = []
    for dtype, dev in ((torch.float32, device), (torch.float64, "cpu")):
        s = sky.to(dtype).to(dev).requires_grad_(True)
        gain, level = sky_match(photo.to(dtype).to(dev), s, mask.to(dev))
        level.sum().backward()
        out.append((gain.double().cpu(), level.detach().double().cpu(), s.grad.double().cpu()))
    for got, want in zip(out[0], out[1]):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    assert float(out[1][2].abs().max()) > 0
