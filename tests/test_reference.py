"""Rung 1 of the ladder: the float64 brute-force renderer is itself right."""

import math

import pytest
import torch

from warpsky import reference

from gaussian_scenes import random_scene


@pytest.mark.parametrize("sh_degree", [None, 3])
def test_reference_gradcheck(sh_degree):
    s = random_scene(n=5, width=9, height=7, seed=3, sh_degree=sh_degree, background="image").to(torch.float64, requires_grad=True)
    names = list(s.params())

    def f(*params):
        kw = dict(zip(names, params))
        return reference.rasterize(kw["means"], kw["quats"], kw["scales"], kw["opacities"], kw["colors"], s.viewmat, s.K,
                                   s.width, s.height, sh_degree=sh_degree, background=kw["background"])

    assert torch.autograd.gradcheck(f, tuple(s.params().values()), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_reference_single_gaussian_by_hand():
    """An isotropic Gaussian on the optical axis: alpha at a pixel is o * exp(-dx^2 / (2 var)),
    var = (f s / z)^2 + eps2d, and rgb (premultiplied) is alpha * colour."""
    f, z, s, o, w, h = 20.0, 2.0, 0.1, 0.8, 11, 11
    K = torch.tensor([[f, 0, 5.5], [0, f, 5.5], [0, 0, 1]], dtype=torch.float64)
    one = lambda *v: torch.tensor([v], dtype=torch.float64)  # noqa: E731
    rgb, alpha, depth = reference.rasterize(one(0.0, 0.0, z), one(1.0, 0.0, 0.0, 0.0), one(s, s, s),
                                            torch.tensor([o], dtype=torch.float64), one(0.2, 0.4, 0.6),
                                            torch.eye(4, dtype=torch.float64), K, w, h)
    var = (f * s / z) ** 2 + 0.3
    for dx in range(4):
        want = o * math.exp(-0.5 * dx * dx / var)
        assert alpha[5, 5 + dx, 0].item() == pytest.approx(want, rel=1e-12)
        assert depth[5, 5 + dx, 0].item() == pytest.approx(want * z, rel=1e-12)
        assert rgb[5, 5 + dx].tolist() == pytest.approx([want * 0.2, want * 0.4, want * 0.6], rel=1e-12)
    # a pixel where o * exp(-sigma) < 1/255 gets nothing
    far = next(dx for dx in range(6) if o * math.exp(-0.5 * dx * dx / var) < 1 / 255)
    assert alpha[5, 5 + far, 0].item() == 0.0
