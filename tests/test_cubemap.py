"""Cubemap lookup: convention, seamlessness, accuracy, gradients (Warp kernel vs float64 twin)."""

import pytest
import torch

from warpsky.ops.cubemap import (
    FACE_NAMES,
    cubemap_directions,
    cubemap_lookup,
    cubemap_lookup_torch,
    face_coords,
    face_of,
)

def smooth(d: torch.Tensor) -> torch.Tensor:
    """A smooth 2-channel function of direction [P, 3] -> [P, 2]."""
    d = torch.nn.functional.normalize(d, dim=-1)
    return torch.stack([0.5 + 0.25 * d[:, 0] + 0.2 * d[:, 1] * d[:, 2], 0.3 * torch.sin(2 * d[:, 2]) + 0.1 * d[:, 0] ** 2], -1)


def cubemap_of(fn, L: int) -> torch.Tensor:
    """[6, C, L, L] cubemap of ``fn`` evaluated at the texel centres."""
    values = fn(cubemap_directions(L).reshape(-1, 3))
    return values.reshape(6, L, L, -1).permute(0, 3, 1, 2).contiguous()


def test_face_axes_and_order():
    assert FACE_NAMES == ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
    axes = torch.tensor([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=torch.float32)
    assert torch.equal(cubemap_directions(1).reshape(6, 3), axes)


def test_opengl_orientation_of_texel_centres():
    # L = 2: row 0 / column 1 of each face sits at (sc, tc) = (+0.5, -0.5) of the OpenGL spec.
    d = cubemap_directions(2)[:, 0, 1] * (1.5**0.5)
    expected = torch.tensor(
        [[1, 0.5, -0.5], [-1, 0.5, 0.5], [0.5, 1, -0.5], [0.5, -1, 0.5], [0.5, 0.5, 1], [-0.5, 0.5, -1]]
    )
    torch.testing.assert_close(d, expected, atol=1e-6, rtol=0)


def test_known_direction_hits_known_texel(device):
    L = 4
    cube = torch.zeros(6, 1, L, L, device=device)
    cube[4, 0, 0, 3] = 1.0  # +Z, row 0, column 3: sc = 0.75, tc = -0.75 -> direction (0.75, 0.75, 1)
    d = torch.tensor([[0.75, 0.75, 1.0], [1.5, 1.5, 2.0], [-0.75, 0.75, 1.0]], device=device)
    torch.testing.assert_close(cubemap_lookup(d, cube).cpu(), torch.tensor([[1.0], [1.0], [0.0]]))


def test_texel_centres_reproduce_texels(device):
    cube = torch.rand(6, 3, 5, 5, device=device)
    out = cubemap_lookup(cubemap_directions(5, device=device).reshape(-1, 3), cube)
    torch.testing.assert_close(out, cube.permute(0, 2, 3, 1).reshape(-1, 3), atol=1e-6, rtol=0)


def test_matches_float64_twin(device):
    g = torch.Generator().manual_seed(1)
    cube = torch.rand(6, 4, 3, 3, generator=g)
    d = torch.randn(3000, 3, generator=g)
    ref = cubemap_lookup_torch(d.double(), cube.double())
    out = cubemap_lookup(d.to(device), cube.to(device)).cpu().double()
    assert (out - ref).abs().max() < 1e-6


def test_seamless_across_edges_and_corners(device):
    g = torch.Generator().manual_seed(2)
    cube = torch.rand(6, 2, 4, 4, generator=g).to(device)
    n, eps = 400, 1e-5
    # points on the 12 edges and 8 corners of the cube, nudged onto each face that meets there
    t = torch.rand(n, 1, generator=g) * 2 - 1
    signs = torch.randint(0, 2, (n, 2), generator=g) * 2.0 - 1
    shift = torch.randint(0, 3, (n, 1), generator=g)
    edge = torch.cat([signs, t], 1).gather(1, (torch.arange(3) + shift) % 3)
    corner = torch.randint(0, 2, (n, 3), generator=g) * 2.0 - 1
    for p in (edge, corner):
        values = [cubemap_lookup((p + eps * torch.randn(n, 3, generator=g)).to(device), cube) for _ in range(4)]
        faces = [face_of(p + eps * torch.randn(n, 3, generator=g)) for _ in range(4)]
        assert len(torch.unique(torch.cat(faces))) == 6  # the nudges really visit several faces
        spread = torch.stack(values).amax(0) - torch.stack(values).amin(0)
        assert spread.max() < 1e-3  # continuous: a jump would be of the order of the texel values (~0.5)


def test_smooth_function_reproduced(device):
    """Bilinear error is second order in 1/L between texel centres, first order in the band of
    half a texel along the face edges (where a tap is replaced by the adjacent face's edge texel)."""
    q = torch.randn(4000, 3, generator=torch.Generator().manual_seed(3))
    band = face_coords(face_of(q), q).abs().amax(-1)
    inner_err = {}
    for L in (16, 32):
        got = cubemap_lookup(q.to(device), cubemap_of(smooth, L).to(device)).cpu()
        err = (got - smooth(q)).abs().amax(-1)
        inner = band < 1 - 1.0 / L
        inner_err[L] = err[inner].max().item()
        assert inner_err[L] < 1.0 / L**2
        assert err[~inner].max() < 0.1 / L
    assert 3.0 < inner_err[16] / inner_err[32] < 5.0


def test_twin_gradcheck():
    g = torch.Generator().manual_seed(4)
    cube = torch.rand(6, 2, 3, 3, generator=g, dtype=torch.float64, requires_grad=True)
    d = torch.randn(40, 3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(cubemap_lookup_torch, (d, cube), eps=1e-6, atol=1e-7)


def test_kernel_gradients_match_twin(device):
    g = torch.Generator().manual_seed(5)
    cube = torch.rand(6, 3, 4, 4, generator=g)
    d = torch.randn(2000, 3, generator=g)
    v = torch.randn(2000, 3, generator=g)
    cw, dw = cube.to(device, copy=True).requires_grad_(), d.to(device, copy=True).requires_grad_()
    (cubemap_lookup(dw, cw) * v.to(device)).sum().backward()
    ct, dt = cube.double().requires_grad_(), d.double().requires_grad_()
    (cubemap_lookup_torch(dt, ct) * v.double()).sum().backward()
    assert (cw.grad.cpu().double() - ct.grad).abs().max() < 1e-4
    rel = (dw.grad.cpu().double() - dt.grad).norm(dim=1) / dt.grad.norm(dim=1).clamp_min(1.0)
    assert rel.max() < 1e-4


def test_cubemap_gradient_without_a_directions_gradient(device):
    """Directions that need no gradient (the training step's sky rays): the cubemap's gradient is
    the same as with one asked for, twice in a row (the directions' adjoint goes to scratch that
    is never zeroed, and nothing reads it), and the directions get none."""
    g = torch.Generator().manual_seed(8)
    cube = torch.rand(6, 3, 4, 4, generator=g).to(device)
    d = torch.randn(500, 3, generator=g).to(device)
    v = torch.randn(500, 3, generator=g).to(device)
    grads = []
    for asked in (True, False, False):
        c, x = cube.clone().requires_grad_(), d.clone().requires_grad_(asked)
        (cubemap_lookup(x, c) * v).sum().backward()
        assert (x.grad is not None) == asked
        grads.append(c.grad)
    # to float rounding: CUDA's atomic sums over the texels come in any order (texel gradients
    # of about 5 here, so the rounding is relative: 1.4e-6 seen on an H100, 2026-12-25)
    torch.testing.assert_close(grads[2], grads[1], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-6, atol=1e-6)


def test_kernel_reads_a_permuted_cubemap_with_its_strides(device):
    """A cubemap viewed through a permute (the sky MLP's [6, L, L, 3] output as [6, 3, L, L]) is
    read with its strides, no copy: the same values as its contiguous copy, exactly, and the same
    gradients (to the order of the atomic adds)."""
    g = torch.Generator().manual_seed(7)
    texels = torch.rand(6, 5, 5, 3, generator=g).to(device)
    d = torch.randn(300, 3, generator=g).to(device)
    v = torch.randn(300, 3, generator=g).to(device)
    permuted = texels.clone().requires_grad_()
    contiguous = texels.permute(0, 3, 1, 2).contiguous().requires_grad_()
    view = permuted.permute(0, 3, 1, 2)
    assert not view.is_contiguous()
    out_view, out_contiguous = cubemap_lookup(d, view), cubemap_lookup(d, contiguous)
    assert torch.equal(out_view, out_contiguous)
    (out_view * v).sum().backward()
    (out_contiguous * v).sum().backward()
    torch.testing.assert_close(permuted.grad.permute(0, 3, 1, 2), contiguous.grad, rtol=1e-6, atol=1e-6)


def test_kernel_cubemap_gradient_matches_finite_differences(device):
    # The lookup is linear in the cubemap, so a unit step per texel gives the exact Jacobian.
    g = torch.Generator().manual_seed(6)
    cube = torch.rand(6, 1, 2, 2, generator=g).to(device)
    d = torch.randn(50, 3, generator=g).to(device)
    v = torch.randn(50, 1, generator=g).to(device)
    base = cubemap_lookup(d, cube)
    fd = torch.zeros(cube.numel())
    for k in range(cube.numel()):
        step = torch.zeros(cube.numel(), device=device)
        step[k] = 1.0
        fd[k] = ((cubemap_lookup(d, cube + step.view_as(cube)) - base) * v).sum().cpu()
    cw = cube.clone().requires_grad_()
    (cubemap_lookup(d, cw) * v).sum().backward()
    torch.testing.assert_close(cw.grad.cpu().flatten(), fd, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "directions, cubemap, name",
    [
        (torch.zeros(4, 2), torch.zeros(6, 1, 2, 2), "directions"),
        (torch.ones(4, 3), torch.zeros(5, 1, 2, 2), "cubemap"),
        (torch.ones(4, 3), torch.zeros(6, 1, 2, 3), "cubemap"),
        (torch.ones(4, 3), torch.zeros(6, 1, 2, 2, dtype=torch.float64), "cubemap"),
        (torch.ones(4, 3), torch.full((6, 1, 2, 2), float("nan")), "cubemap"),
        (torch.full((4, 3), float("nan")), torch.zeros(6, 1, 2, 2), "directions"),
        (torch.zeros(4, 3), torch.zeros(6, 1, 2, 2), "directions"),
    ],
)
def test_bad_input_raises(directions, cubemap, name):
    with pytest.raises(ValueError, match=name):
        cubemap_lookup(directions, cubemap)
