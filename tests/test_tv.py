"""warpsky.ops.tv: the TV pairs' squared differences of cubemaps (Warp, float32, read from the
cubemap itself) against the float64 torch twin on their padded faces, on every device, and the
twin against finite differences."""

import pytest
import torch

from warpsky.ops import tv
from warpsky.ops.cubemap import padded_rings
from warpsky.ops.tv import cube_tv, ring_tv_torch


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


def _twin(cube: torch.Tensor) -> torch.Tensor:
    L = cube.shape[-1]
    return ring_tv_torch(padded_rings(cube).reshape(-1, L + 2, L + 2))


@pytest.mark.parametrize("shape,scale", [((6, 1, 1, 1), 1.0), ((6, 3, 5, 5), 1.0), ((2, 6, 4, 16, 16), 1.0),
                                         ((6, 2, 9, 9), 1e3), ((6, 1, 4, 4), 1e-3)])
def test_warp_matches_the_float64_twin(device, shape, scale):
    """Value and gradient (times a non-unit upstream gradient and a kernel scale) to float32
    rounding, on cubemaps from 1 x 1 faces up and with a leading batch dimension, with large
    and small texel values: the kernels read each padded face's border from the right texels
    of the neighbouring faces, and add each texel's gradient from every ring that copies it."""
    g = torch.Generator().manual_seed(sum(shape))
    cube = scale * torch.rand(shape, generator=g, dtype=torch.float64)
    c64 = cube.clone().requires_grad_(True)
    want = _twin(c64) * 0.25
    (want_grad,) = torch.autograd.grad(want * 0.37, c64)
    c32 = cube.float().to(device).requires_grad_(True)
    got = cube_tv(c32, 0.25)
    (grad,) = torch.autograd.grad(got * 0.37, c32)
    assert got.dtype == torch.float32 and got.shape == () and got.device.type == device.type
    assert grad.shape == shape
    torch.testing.assert_close(got.double().cpu(), want, rtol=1e-5, atol=0.0)
    torch.testing.assert_close(grad.double().cpu(), want_grad, rtol=1e-5, atol=1e-6 * want_grad.abs().max().item())


@pytest.mark.parametrize("span", [1, 3, 4])
def test_every_span_of_columns_gives_the_twins_value_and_the_same_gradient(device, monkeypatch, span):
    """A thread taking ``span`` columns (1: CUDA's choice; 3: runs that end past the row; 4: a
    divisor of the face) in place of the device's choice: the twin's value to float32 rounding,
    and the gradient of the device's choice bit for bit (each texel's sum is the same
    whatever the thread that makes it)."""
    g = torch.Generator().manual_seed(11)
    cube = torch.rand(6, 2, 8, 8, generator=g, dtype=torch.float64)
    c32 = cube.float().to(device).requires_grad_(True)
    (default_grad,) = torch.autograd.grad(cube_tv(c32, 0.5), c32)
    monkeypatch.setattr(tv, "columns_per_thread", lambda device, columns: span)
    got = cube_tv(c32, 0.5)
    (grad,) = torch.autograd.grad(got, c32)
    torch.testing.assert_close(got.double().cpu(), _twin(cube) * 0.5, rtol=1e-5, atol=0.0)
    torch.testing.assert_close(grad, default_grad, rtol=0, atol=0)


def test_the_cpu_takes_a_row_a_thread_and_cuda_a_texel():
    assert tv.columns_per_thread(torch.device("cpu"), 257) == 257
    assert tv.columns_per_thread(torch.device("cuda", 0), 257) == 1


def test_warp_reads_a_strided_cubemap_as_its_values(device):
    """A permuted (non-contiguous) cubemap view gives the contiguous copy's gradient, bit for bit
    (the backward gathers: no atomic sums in any order)."""
    g = torch.Generator().manual_seed(5)
    base = torch.rand(6, 8, 8, 3, generator=g).to(device)
    view = base.permute(0, 3, 1, 2).requires_grad_(False)
    a = view.clone().requires_grad_(True)
    b = view.contiguous().requires_grad_(True)
    ga = torch.autograd.grad(cube_tv(a), a)[0]
    gb = torch.autograd.grad(cube_tv(b), b)[0]
    torch.testing.assert_close(ga, gb, rtol=0, atol=0)  # no atomics: the same bits


def test_warp_rejects_what_is_not_cubemaps(device):
    with pytest.raises(ValueError, match="cubemap must be"):
        cube_tv(torch.zeros(5, 2, 4, 4, device=device))
    with pytest.raises(ValueError, match="cubemap must be"):
        cube_tv(torch.zeros(6, 2, 4, 5, device=device))
    with pytest.raises(ValueError, match="float32"):
        cube_tv(torch.zeros(6, 1, 4, 4, dtype=torch.float64, device=device))
    with pytest.raises(ValueError, match="rings must be"):
        ring_tv_torch(torch.zeros(2, 4, 5))
