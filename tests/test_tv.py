"""warpsky.ops.tv: the TV pairs' squared differences of padded faces (Warp, float32) against the
float64 torch twin, on every device, and the twin against finite differences."""

import pytest
import torch

from warpsky.ops.tv import ring_tv, ring_tv_torch


def _rings(m: int, L: int, seed: int, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return scale * torch.rand(m, L + 2, L + 2, generator=g, dtype=torch.float64)


def test_twin_counts_the_pairs_inside_and_across_the_faces():
    """One texel of 1 among zeros: inside the face, its four pairs; on the border ring (not a
    corner), its one pair across the edge into the face; a border corner is in no pair."""
    L = 3
    for (a, b), pairs in (((2, 2), 4), ((0, 2), 1), ((2, L + 1), 1), ((0, 0), 0), ((L + 1, L + 1), 0)):
        rings = torch.zeros(1, L + 2, L + 2, dtype=torch.float64)
        rings[0, a, b] = 1.0
        assert ring_tv_torch(rings).item() == pairs, (a, b)


def test_twin_matches_finite_differences():
    rings = _rings(2, 3, seed=1).requires_grad_(True)
    assert torch.autograd.gradcheck(ring_tv_torch, (rings,))


@pytest.mark.parametrize("m,L,scale", [(1, 1, 1.0), (6, 5, 1.0), (18, 16, 1.0), (12, 9, 1e3), (6, 4, 1e-3)])
def test_warp_matches_the_float64_twin(device, m, L, scale):
    """Value and gradient (times a non-unit upstream gradient) to float32 rounding, on rings
    from 1 x 1 faces up, with large and small texel values."""
    rings = _rings(m, L, seed=m + L, scale=scale)
    r64 = rings.clone().requires_grad_(True)
    want = ring_tv_torch(r64)
    (want_grad,) = torch.autograd.grad(want * 0.37, r64)
    r32 = rings.float().to(device).requires_grad_(True)
    got = ring_tv(r32)
    (grad,) = torch.autograd.grad(got * 0.37, r32)
    assert got.dtype == torch.float32 and got.shape == () and got.device.type == device.type
    torch.testing.assert_close(got.double().cpu(), want, rtol=1e-5, atol=0.0)
    torch.testing.assert_close(grad.double().cpu(), want_grad, rtol=1e-5, atol=1e-6 * want_grad.abs().max().item())


def test_warp_rejects_what_is_not_padded_faces(device):
    with pytest.raises(ValueError, match="rings must be"):
        ring_tv(torch.zeros(2, 4, 5, device=device))
    with pytest.raises(ValueError, match="rings must be"):
        ring_tv(torch.zeros(4, 4, device=device))
    with pytest.raises(ValueError, match="float32"):
        ring_tv(torch.zeros(1, 4, 4, dtype=torch.float64, device=device))
