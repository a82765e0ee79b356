"""torch.compile of the networks (SkyAwareModel.compile_parts, ``warpsky train --compile``): the
same values and gradients as eager execution, one trace per part across the sizes a run changes
(the photo's, the Gaussian count), and the choice of ``--compile``.

Most tests trace with a backend that counts Dynamo's graphs and runs them as traced (fast, no code
generation): what compile_parts decides (which parts, which sizes symbolic, where the graph
stops) is what they check. One test runs Inductor itself, the backend training uses (C++ code on
the CPU, Triton on CUDA).
"""

import functools

import pytest
import torch

from test_models import inputs, small
from warpsky.commands.train import choose_compile
from warpsky.config import LossConfig, preset
from warpsky.losses import sky_aware_loss
from warpsky.models import SkyAwareModel
from warpsky.run_folder import open_scene
from warpsky.train.loop import Trainer


class Graphs:
    """A torch.compile backend that counts the graphs Dynamo hands it and runs them unchanged."""

    def __init__(self):
        self.count = 0

    def __call__(self, gm, example_inputs):
        self.count += 1
        return gm.forward


def one_step(model: SkyAwareModel, n: int, h: int = 20, w: int = 30, seed: int = 3):
    """Loss and gradients of one method-like step of ``model`` on a photo of h x w px and n
    Gaussians with SH degree 3: appearance with the sky colour match, the bake, the loss."""
    g = torch.Generator().manual_seed(seed)
    photo, sky, static = inputs(h=h, w=w)
    rays = torch.nn.functional.normalize(torch.randn(1, h, w, 3, generator=g), dim=-1)
    sh = torch.randn(n, 16, 3, generator=g, requires_grad=True)
    features = torch.randn(n, model.feature_dim, generator=g, requires_grad=True)
    app = model(photo, sky, static, sky_rays=rays)
    baked = model.bake_colors(sh, features, app)
    image = (photo[0].permute(1, 2, 0) * (0.5 + 0.1 * baked[:, 0].mean()) + 0.3 * app.sky_cubemap.mean()).clamp(0, 1)
    terms = sky_aware_loss(image, photo[0].permute(1, 2, 0), torch.full((h, w, 1), 0.5), torch.zeros(h, w), sky[0, 0],
                           app.l_s, app.l_b, model.sky.implicit, LossConfig(), sky_level=app.sky_level)
    loss = terms["total"] + app.l_sf.square().mean()
    model.zero_grad()
    loss.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters()}
    return loss.detach(), grads, sh.grad, features.grad


def assert_same_step(eager, compiled, rtol=1e-5, atol=1e-7):
    (l0, g0, sh0, f0), (l1, g1, sh1, f1) = eager, compiled
    torch.testing.assert_close(l1, l0, rtol=rtol, atol=atol)
    assert g0.keys() == g1.keys()
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=rtol, atol=atol, msg=name)
    torch.testing.assert_close(sh1, sh0, rtol=rtol, atol=atol)
    torch.testing.assert_close(f1, f0, rtol=rtol, atol=atol)


def test_compiled_parts_give_the_eager_values_and_gradients():
    eager, compiled = small(), small()
    graphs = Graphs()
    compiled.compile_parts(backend=graphs)
    assert_same_step(one_step(eager, 50), one_step(compiled, 50))
    # the photo encoders (one graph for both: one class, whose weights Dynamo takes as inputs),
    # the neural sky, the sky match, the fine sky encoder, the bake
    assert graphs.count == 5


def test_a_new_photo_size_or_gaussian_count_traces_nothing_again():
    """A refine changes the Gaussian count every few hundred steps, and a collection's photos
    come in many sizes: Dynamo's default would trace again for each and, after 8, fall back to
    eager for good. compile_parts makes those sizes symbolic from the first trace."""
    model = small()
    graphs = Graphs()
    model.compile_parts(backend=graphs)
    one_step(model, 50)
    first = graphs.count
    for n, (h, w) in zip((70, 90, 130, 400), ((20, 30), (24, 30), (30, 20), (26, 34))):
        eager = small()
        eager.load_state_dict(model.state_dict())
        assert_same_step(one_step(eager, n, h, w), one_step(model, n, h, w))
    assert graphs.count == first


def test_compile_keeps_the_state_dict_keys():
    model = small()
    keys = list(model.state_dict())
    model.compile_parts(backend=Graphs())
    assert list(model.state_dict()) == keys


def test_inductor_gives_the_eager_values_and_gradients():
    """The backend training uses, with its code generation (C++ on the CPU): float rounding apart,
    the same step."""
    eager, compiled = small(), small()
    compiled.compile_parts()
    assert_same_step(one_step(eager, 40), one_step(compiled, 40), rtol=1e-4, atol=1e-6)


def test_a_compiled_trainer_takes_the_eager_steps(synth_scene, monkeypatch):
    """Trainer(compile=True) compiles its networks (here with the counting backend) and trains as
    the eager one does: same losses, same Gaussians after a few steps."""
    graphs = Graphs()
    monkeypatch.setattr(SkyAwareModel, "compile_parts",
                        functools.partialmethod(SkyAwareModel.compile_parts, backend=graphs))
    cfg = preset("fast").replace(iterations=4, max_side=32)
    scene = open_scene(synth_scene, cfg)
    eager, compiled = Trainer(scene, cfg), Trainer(scene, cfg, compile=True)
    for _ in range(3):
        row0, row1 = eager.train_step(), compiled.train_step()
        assert row1["total"] == pytest.approx(row0["total"], rel=1e-5)
    assert graphs.count > 0
    for name, p in eager.model.params.items():
        torch.testing.assert_close(compiled.model.params[name], p, rtol=1e-4, atol=1e-6, msg=name)


def test_the_baseline_has_nothing_to_compile(synth_scene):
    cfg = preset("fast").replace(iterations=2, max_side=32, baseline=True)
    assert Trainer(open_scene(synth_scene, cfg), cfg, compile=True).model.networks is None


def test_compile_choice(monkeypatch):
    assert choose_compile("on", "cpu") == (True, "--compile on")
    assert choose_compile("off", "cuda") == (False, "--compile off")
    assert choose_compile("auto", "cpu") == (False, "--compile auto: off on the CPU")
    monkeypatch.setattr("importlib.util.find_spec", lambda name: None)
    assert choose_compile("auto", "cuda:0") == (False, "--compile auto: off, Triton is not installed")
    monkeypatch.setattr("importlib.util.find_spec", lambda name: object())
    assert choose_compile("auto", "cuda") == (True, "--compile auto: on CUDA with Triton")
