"""The fused SSIM map (warpsky.ops.ssim, two Warp kernels) against a float64 torch twin written
here, kornia's map (what the loss used before), finite differences, on every device."""

import pytest
import torch
import torch.nn.functional as F
from kornia.metrics import ssim as kornia_ssim

from warpsky.ops.ssim import C1, C2, gaussian_window, ssim_map


def fold(u: torch.Tensor, n: int) -> torch.Tensor:
    """Indices ``u`` reflected into [0, n) without repeating the edge, as often as it takes."""
    if n == 1:
        return torch.zeros_like(u)
    u = u % (2 * (n - 1))
    return torch.where(u >= n, 2 * (n - 1) - u, u)


def ssim_twin(x: torch.Tensor, y: torch.Tensor, window: int = 11) -> torch.Tensor:
    """The SSIM map [H, W, C] in the dtype of x and y [H, W, C]: reflect padding (an index
    gather), then the separable Gaussian window as two depthwise convolutions (differentiable by
    autograd)."""
    r, (h, w, c) = window // 2, x.shape
    t = torch.arange(-r, r + 1, dtype=x.dtype)
    g = torch.exp(-t * t / (2 * 1.5**2))
    g = g / g.sum()
    rows, cols = fold(torch.arange(-r, h + r), h), fold(torch.arange(-r, w + r), w)

    def blur(z):  # [H, W, C] -> [H, W, C]
        z = z[rows][:, cols].permute(2, 0, 1)[None]
        z = F.conv2d(z, g.view(1, 1, 1, -1).expand(c, 1, 1, window), groups=c)
        z = F.conv2d(z, g.view(1, 1, -1, 1).expand(c, 1, window, 1), groups=c)
        return z[0].permute(1, 2, 0)

    m1, m2 = blur(x), blur(y)
    s11, s22, s12 = blur(x * x) - m1 * m1, blur(y * y) - m2 * m2, blur(x * y) - m1 * m2
    return (2 * m1 * m2 + C1) * (2 * s12 + C2) / ((m1 * m1 + m2 * m2 + C1) * (s11 + s22 + C2))


def pair(h, w, c=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(h, w, c, generator=g, dtype=torch.float64)
    y = (x + 0.3 * torch.randn(h, w, c, generator=g, dtype=torch.float64)).clamp(0, 1)
    return x, y


def test_gaussian_window():
    g = gaussian_window(11, torch.device("cpu")).double()
    t = torch.arange(-5, 6, dtype=torch.float64)
    want = torch.exp(-t * t / (2 * 1.5**2))
    torch.testing.assert_close(g, want / want.sum(), rtol=1e-6, atol=0)


@pytest.mark.parametrize("h, w", [(17, 23), (6, 7), (3, 4), (2, 2), (1, 5)])
def test_twin_is_kornias_map(h, w):
    """The twin is kornia's SSIM (the metric, and the loss before these kernels) in float64,
    images narrower than the window included."""
    x, y = pair(h, w)
    k = kornia_ssim(x.permute(2, 0, 1)[None], y.permute(2, 0, 1)[None], 11, max_val=1.0, eps=0.0)[0].permute(1, 2, 0)
    torch.testing.assert_close(ssim_twin(x, y), k, rtol=0, atol=1e-12)


def test_twin_gradcheck():
    x, y = pair(7, 8, 2, seed=1)
    x.requires_grad_()
    assert torch.autograd.gradcheck(lambda t: ssim_twin(t, y, 5), (x,), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("h, w, window", [(16, 20, 11), (7, 9, 11), (40, 33, 11), (12, 6, 3), (9, 30, 7), (3, 4, 11),
                                          (2, 2, 11), (1, 5, 11)])
def test_map_and_gradient_match_the_twin(device, h, w, window):
    """Images where the window reaches past both borders (7 x 9 with 11 taps), folds back more
    than once (3 x 4, 2 x 2, a single row), or not, square and not, other window sizes: map and
    gradient equal the float64 twin's to float32 rounding."""
    x, y = pair(h, w, seed=h * w)
    v = torch.randn(h, w, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    xt = x.clone().requires_grad_()
    want = ssim_twin(xt, y, window)
    (want * v).sum().backward()
    xw = x.float().to(device).requires_grad_()
    got = ssim_map(xw, y.float().to(device), window)
    (got * v.float().to(device)).sum().backward()
    assert (got.detach().cpu().double() - want.detach()).abs().max() < 1e-5
    assert (xw.grad.cpu().double() - xt.grad).abs().max() < 1e-5 * xt.grad.abs().max().clamp_min(1.0)


def test_gradient_matches_finite_differences(device):
    """Central differences of the kernel itself (float32, step 1e-2) at pixels on the corners,
    the edges and inside."""
    x, y = pair(9, 12, seed=5)
    x, y = x.float().to(device), y.float().to(device)
    v = torch.randn(9, 12, 3, generator=torch.Generator().manual_seed(6)).to(device)
    xw = x.clone().requires_grad_()
    (ssim_map(xw, y) * v).sum().backward()
    eps = 1e-2
    for i, j, c in [(0, 0, 0), (0, 11, 1), (8, 5, 2), (4, 0, 0), (4, 6, 1), (2, 9, 2)]:
        up, down = x.clone(), x.clone()
        up[i, j, c] += eps
        down[i, j, c] -= eps
        fd = float(((ssim_map(up, y) - ssim_map(down, y)) * v).sum()) / (2 * eps)
        assert abs(float(xw.grad[i, j, c]) - fd) < 5e-3 * max(1.0, abs(fd)), (i, j, c)


def test_leading_dimensions_and_no_gradient_without_request(device):
    x, y = pair(10, 11, seed=7)
    x, y = x.float().to(device), y.float().to(device)
    both = ssim_map(torch.stack([x, y]), torch.stack([y, y]))
    torch.testing.assert_close(both[0], ssim_map(x, y), rtol=0, atol=0)
    torch.testing.assert_close(both[1], torch.ones_like(y), rtol=0, atol=1e-6)  # identical images: 1
    assert not ssim_map(x, y).requires_grad


@pytest.mark.parametrize("x, y, window, match", [
    (torch.zeros(8, 8, 3), torch.zeros(8, 9, 3), 11, "both be"),
    (torch.zeros(8, 8, 3, dtype=torch.float64), torch.zeros(8, 8, 3, dtype=torch.float64), 11, "float32"),
    (torch.zeros(8, 8, 3), torch.zeros(8, 8, 3), 4, "odd"),
])
def test_bad_input_is_named(x, y, window, match):
    with pytest.raises(ValueError, match=match):
        ssim_map(x, y, window)


def test_dssim_loss_is_the_twins_on_every_device(device):
    """masked_dssim (fused kernels on CUDA, kornia's map on the CPU) is 1 - the masked mean of
    the float64 twin's map, and its gradient is the twin's."""
    from warpsky.losses import masked_dssim

    x, y = pair(14, 19, seed=8)
    mask = (torch.rand(14, 19, generator=torch.Generator().manual_seed(9)) > 0.3).double()
    xt = x.clone().requires_grad_()
    filled = mask[..., None] * xt + (1 - mask[..., None]) * y
    want = 1 - (mask[..., None] * ssim_twin(filled, y)).sum() / (3 * mask.sum())
    want.backward()
    xw = x.float().to(device).requires_grad_()
    got = masked_dssim(xw, y.float().to(device), mask.float().to(device))
    got.backward()
    assert abs(float(got.detach()) - float(want.detach())) < 1e-6
    assert (xw.grad.cpu().double() - xt.grad).abs().max() < 1e-5 * xt.grad.abs().max()
