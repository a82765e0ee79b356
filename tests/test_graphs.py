"""The training step's CUDA graphs of the photo encoders, the neural sky and the fine sky encoder
(warpsky/train/graphs.py): the same values and gradients as the eager modules, over optimiser
steps, and the eager modules everywhere outside the trainer's appearance; the encoders' padded
inputs give the unpadded ones' values. The graphs' tests run on cuda:0 where present and on the
CPU through an emulated capture (tests/graph_emulation.py), so CI runs the graphs' own code."""

import copy
import functools

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from graph_emulation import emulate

from warpsky.config import ModelConfig, preset
from warpsky.losses import total_variation
from warpsky.models import SkyAwareModel
from warpsky.run_folder import open_scene
from warpsky.models.appearance import AppearanceMLP
from warpsky.models.appearance import bake_dc
from warpsky.train.graphs import (GraphedModule, MLPGraphs, _AppearanceCall, _BakedDC, _EncodersCall,
                                  _PaddedAppearance, _PaddedEncoders, _SkyOfEncoders, capture_parts, module_gradients,
                                  spread_directions)
from warpsky.train.loop import Trainer

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="CUDA graphs need a CUDA device; none here")


@pytest.fixture(params=["cpu", pytest.param("cuda", marks=needs_cuda)])
def graph_device(request, monkeypatch) -> str:
    """The device a test of the graphs runs on: the CPU through the emulated capture
    (tests/graph_emulation.py: the graphs' own code, replays of recorded ops), and cuda:0 where
    there is one (torch's capture)."""
    if request.param == "cpu":
        emulate(monkeypatch)
    return request.param

SMALL = dict(embedding_dim=16, encoder_input_size=64, encoder_channels=(8, 16), cubemap_channels=4, cubemap_size=16,
             sky_hidden=32, fine_sky_input_size=16, fine_sky_channels=(8, 16), fine_sky_dim=16, appearance_hidden=32)


#: photo sizes [H, W] of consecutive steps, and the crops their encoders read (columns): landscape,
#: portrait, odd sizes, a square, a narrow window (the resized input's sizes then change each step)
PHOTOS = [((40, 57), slice(None)), ((64, 33), slice(None)), ((45, 70), slice(10, 41)), ((63, 63), slice(None)),
          ((30, 90), slice(3, 12))]


def _photo(shape: tuple[int, int], columns: slice, generator: torch.Generator, **like):
    """(photo [1, 3, H, w], sky mask, static mask [1, 1, H, w]) of a random photo's ``columns``."""
    h, w = shape
    photo = torch.rand(1, 3, h, w, generator=generator).to(**like)
    labels = torch.randint(0, 3, (1, 1, h, w), generator=generator).to(like["device"])
    return (photo[..., columns], (labels == 2).to(like["dtype"])[..., columns],
            (labels == 1).to(like["dtype"])[..., columns])


def _step_loss(encoders, sky, fine, photo, gain: torch.Tensor, weights: tuple[torch.Tensor, ...]):
    """A loss through every part as the step chains them: the encoders, the sky of l_s, scaled by a
    gain, into the fine encoder."""
    l_s, l_b = encoders(*photo)
    cube = sky(l_s)
    l_sf = fine(l_s, cube * gain)
    return (cube * weights[0]).sum() + (l_sf * weights[1]).sum() + (l_b * weights[2]).sum()


FIELDS = ("l_s", "l_b", "l_sf", "sky_cubemap", "sky_gain", "sky_level", "sky_seen")


def _appearance_case(shape, columns, generator, **like):
    """(photo, sky mask, static mask of ``columns``, jittered-like sky rays [1, H, W, 3]) of a
    random photo of ``shape``; about a third of its pixels sky."""
    photo, sky, static = _photo(shape, columns, generator, **like)
    rays = torch.randn(1, *shape, 3, generator=generator).to(**like)
    return photo, sky, static, rays


def _appearance_loss(app, weights: dict[str, torch.Tensor], net) -> torch.Tensor:
    """A loss through every field of ``app`` that has a gradient, and its TV term (the graph's
    ``sky_tv``, else that of ``net``'s implicit cubemap, as the loss computes it)."""
    tv = app.sky_tv if app.sky_tv is not None else total_variation(net.sky.implicit)
    return sum((getattr(app, k) * w).sum() for k, w in weights.items() if getattr(app, k).requires_grad) + 3.0 * tv


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_padded_appearance_gives_the_eager_values_and_gradients(dtype):
    """_AppearanceCall over _PaddedAppearance run eager (the graph's module; on the CPU): for each
    photo of PHOTOS in a canvas larger than all, every field of the Appearance (embeddings, the
    gained cubemap, gain, level error, the sky seen along the rays) and every parameter's
    gradient of a loss through them and the TV term (the graph's, against the loss's own)
    agree with SkyAwareModel.forward's own to float32 rounding: the match's sums over the
    zero-padded canvas are those over the photo's columns. In float64 too (the CUDA graph
    test's dtype), where both look the sky up in float32."""
    torch.manual_seed(0)
    net = SkyAwareModel(ModelConfig(**SMALL)).to(dtype)
    assert net.fine_sky is not None and net.config.sky_colour_match
    module, calls = _PaddedAppearance(net, tv=True), []

    def graphed(*inputs):
        calls.append([tuple(x.shape) for x in inputs])
        return module(*inputs)

    call = _AppearanceCall(graphed, net, canvas=(70, 95))
    g = torch.Generator().manual_seed(5)
    for shape, columns in PHOTOS:
        case = _appearance_case(shape, columns, g, device="cpu", dtype=dtype)
        results = []
        for routed in (False, True):
            net.zero_grad(set_to_none=True)
            with net.parts({"appearance": call} if routed else {}):
                app = net(*case[:3], sky_rays=case[3], columns=columns)
            if not routed:
                weights = {k: torch.randn(getattr(app, k).shape, generator=g).to(getattr(app, k).dtype) for k in FIELDS}
            _appearance_loss(app, weights, net).backward()
            assert (app.sky_tv is not None) == routed
            results.append(({k: getattr(app, k).detach() for k in FIELDS},
                            {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}))
        (eager, eager_grads), (padded, padded_grads) = results
        for k in FIELDS:
            torch.testing.assert_close(padded[k], eager[k], rtol=1e-5, atol=1e-6, msg=f"{shape} {columns} {k}")
        assert padded_grads.keys() == eager_grads.keys() and len(eager_grads) > 20
        for n, grad in eager_grads.items():
            torch.testing.assert_close(padded_grads[n], grad, rtol=1e-4, atol=1e-6, msg=f"{shape} {columns} {n}")
    # one call a photo, on inputs of the fixed sizes
    assert calls == [[(2, 3, 64, 64), (2,), (70, 95, 3), (70, 95, 3), (70, 95)]] * len(PHOTOS)


def test_rays_past_a_view_look_along_distinct_unit_directions():
    """The canvas past a view (its zero rays) looks along spread_directions: finite unit
    vectors, no two alike, so that the lookup's backward spreads those pixels' (zero) adds over
    the cubemap instead of piling them onto the four texels of one direction."""
    d = spread_directions(30, 40, torch.device("cpu"), torch.float32)
    assert d.shape == (30, 40, 3) and bool(torch.isfinite(d).all())
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(30, 40), rtol=0, atol=1e-5)
    flat = d.reshape(-1, 3)
    gaps = torch.cdist(flat, flat) + 10.0 * torch.eye(flat.shape[0])
    assert float(gaps.min()) > 0.02  # 1,200 points: about 0.1 apart on the unit sphere
    assert float(flat[:, 2].max()) > 0.99 and float(flat[:, 2].min()) < -0.99  # pole to pole


def test_padded_appearance_refuses_a_view_larger_than_its_canvas():
    net = SkyAwareModel(ModelConfig(**SMALL))
    call = _AppearanceCall(_PaddedAppearance(net), net, canvas=(40, 50))
    case = _appearance_case((41, 50), slice(None), torch.Generator().manual_seed(0), device="cpu", dtype=torch.float32)
    with net.parts({"appearance": call}), pytest.raises(ValueError, match="41 x 50 px does not fit .* 40 x 50"):
        net(*case[:3], sky_rays=case[3])


class _CaptureHazards(TorchDispatchMode):
    """Records the ops that a CUDA graph capture refuses, or would bake in as constants, where
    the CPU runs them without complaint: tensors made from host data (``aten.lift_fresh``:
    ``torch.tensor``, a scalar's setitem; on CUDA a copy from pageable memory) and reads of a
    tensor's value on the host (``aten._local_scalar_dense``: ``.item()``, ``float(t)``, ``if t``;
    ``aten.nonzero`` and boolean-mask indexing, whose sizes need the values)."""

    HAZARDS = (torch.ops.aten.lift_fresh.default, torch.ops.aten._local_scalar_dense.default,
               torch.ops.aten.nonzero.default)

    def __init__(self):
        super().__init__()
        self.found: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        masks = [a for a in args[1] if isinstance(a, torch.Tensor) and a.dtype == torch.bool] \
            if func is torch.ops.aten.index.Tensor else []
        if func in self.HAZARDS or masks:
            self.found.append(str(func))
        return func(*args, **(kwargs or {}))


def _capture_hazards(module: torch.nn.Module, sample: tuple[torch.Tensor, ...]) -> list[str]:
    """The hazards (:class:`_CaptureHazards`) of ``module``'s forward on ``sample`` and the
    backward of the sum of its floating outputs, as GraphedModule captures them (one call
    before, as its warm-up iterations, to fill the caches that a first call builds)."""
    def step():
        outs = [o for o in _as_list(module(*sample)) if o.requires_grad]
        wrt = [p for p in module.parameters()] + [x for x in sample if x.requires_grad]
        torch.autograd.grad(sum(o.sum() for o in outs), wrt, allow_unused=True)
    step()
    with _CaptureHazards() as mode:
        step()
    return mode.found


def _as_list(x) -> list:
    return list(x) if isinstance(x, (tuple, list)) else [x]


def test_capture_hazards_are_found_on_the_cpu():
    """The check itself: a scalar's setitem (the appearance graph's first capture failed on an
    H200 on it, 2026-12-25) and an ``.item()`` are found; the same values from device ops are not."""
    class Setitem(torch.nn.Module):
        def forward(self, x):
            up = torch.zeros(3, dtype=x.dtype)
            up[2] = 1.0
            return x * up + x.sum().item()

    class DeviceOps(torch.nn.Module):
        def forward(self, x):
            return x * torch.nn.functional.pad(torch.ones(1, dtype=x.dtype), (2, 0)) + x.sum()

    x = torch.rand(4, 3, requires_grad=True)
    assert _capture_hazards(Setitem(), (x,)) == ["aten.lift_fresh.default", "aten._local_scalar_dense.default"]
    assert _capture_hazards(DeviceOps(), (x,)) == []


def test_graphed_modules_have_no_capture_hazards():
    """Every module that capture_parts graphs, forward and backward on the samples it captures
    with (random values in place of zeros), is free of capture hazards: the CPU's check of what
    only a CUDA capture would otherwise refuse."""
    torch.manual_seed(0)
    net = SkyAwareModel(ModelConfig(**SMALL))
    S, (hc, wc) = net.sky_encoder.input_size, (30, 40)
    valid = torch.tensor([S, S - 7])
    appearance = (torch.rand(2, 3, S, S), valid, torch.randn(hc, wc, 3), torch.rand(hc, wc, 3),
                  (torch.rand(hc, wc) > 0.5).float())
    appearance[2][:3] = 0.0  # zero rays past the view
    L = net.sky.size
    n = 300
    cases = {
        "appearance": (_PaddedAppearance(net, tv=True), appearance),
        "encoders": (_PaddedEncoders(net.sky_encoder, net.building_encoder, net.sky), appearance[:2]),
        "sky": (net.sky, (torch.rand(1, net.sky_embedding_dim, requires_grad=True),)),
        "fine_sky": (net.fine_sky, (torch.rand(1, net.sky_embedding_dim, requires_grad=True),
                                    torch.rand(1, 6, 3, L, L, requires_grad=True))),
        "baked_dc": (_BakedDC(net.appearance_mlp),
                     (torch.rand(n, 1, 3, requires_grad=True), torch.rand(n, net.appearance_mlp.feature_dim),
                      torch.rand(1, net.fine_sky_dim, requires_grad=True), torch.rand(1, 16, requires_grad=True))),
    }
    assert net.appearance_mlp.feature_dim > 0
    for name, (module, sample) in cases.items():
        assert _capture_hazards(module, sample) == [], name


def test_graphed_gradients_come_in_their_parameters_layout():
    """The gradients a graphed backward gives its parameters (module_gradients) have each
    parameter's strides and autograd's values: the appearance module's autograd.grad gives its
    fine sky encoder's convolution weights channels-last (on the CPU as here, and on an H200,
    where the fused Adam refused them, 2026-12-25), AccumulateGrad would not."""
    torch.manual_seed(0)
    net = SkyAwareModel(ModelConfig(**SMALL))
    module = _PaddedAppearance(net, tv=True)
    S, (hc, wc) = net.sky_encoder.input_size, (30, 40)
    inputs = (torch.rand(2, 3, S, S), torch.tensor([S, S - 7]), torch.randn(hc, wc, 3), torch.rand(hc, wc, 3),
              (torch.rand(hc, wc) > 0.5).float())
    params = [p for p in module.parameters() if p.requires_grad]
    outs = [o for o in module(*inputs) if o.requires_grad]
    weights = tuple(torch.randn(o.shape) for o in outs)
    raw = torch.autograd.grad(outs, params, weights, retain_graph=True, allow_unused=True)
    none, laid = module_gradients(outs, weights, [], tuple(params))
    assert none == ()
    moved = [n for (n, p), g in zip(module.named_parameters(), raw) if g is not None and g.stride() != p.stride()]
    assert "fine_sky.features.0.weight" in moved
    assert len(laid) == len(params)
    for p, a, b in zip(params, laid, raw):
        assert (a is None) == (b is None)
        if a is not None:
            assert a.stride() == p.stride() and torch.equal(a, b)


def test_padded_encoders_give_the_unpadded_values_and_gradients():
    """The encoders' graph input (warpsky.train.graphs): each photo's masked, resized input
    zero-padded to input_size x input_size with its valid size, through PhotoEncoder.embed, gives
    l_s, l_b and every encoder weight's gradient of the eager encoders to 1e-12 (float64) at each
    size of PHOTOS: the padding changes nothing but the rounding of the mean."""
    torch.manual_seed(0)
    model = SkyAwareModel(ModelConfig(**SMALL)).double()
    padded = _EncodersCall(_PaddedEncoders(model.sky_encoder, model.building_encoder), model)
    g = torch.Generator().manual_seed(1)
    for shape, columns in PHOTOS:
        photo = _photo(shape, columns, g, dtype=torch.float64, device="cpu")
        results = []
        for encoders in (padded, lambda p, s, b: (model.sky_encoder(p, s), model.building_encoder(p, b))):
            model.zero_grad(set_to_none=True)
            l_s, l_b = encoders(*photo)
            ((l_s * torch.arange(16.0, dtype=torch.float64)).sum() + (l_b ** 2).sum()).backward()
            results.append((l_s.detach(), l_b.detach(), {n: p.grad.clone() for n, p in model.named_parameters()
                                                         if p.grad is not None}))
        (s_p, b_p, grads_p), (s_e, b_e, grads_e) = results
        torch.testing.assert_close(s_p, s_e, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(b_p, b_e, rtol=1e-12, atol=1e-12)
        assert sorted(grads_p) == sorted(grads_e) and any(n.startswith("sky_encoder.features") for n in grads_e)
        for name in grads_e:
            torch.testing.assert_close(grads_p[name], grads_e[name], rtol=1e-12, atol=1e-12, msg=f"{name} at {shape}")


def test_the_encoders_graph_hands_its_sky_to_the_sky_call_of_its_l_s_once():
    """_SkyOfEncoders (on the CPU, the padded encoders with the sky as the 'graph'): the sky
    call with the l_s the encoders just gave returns the cubemap they computed (the same tensor,
    once); any other call runs the eager sky, with the same values."""
    torch.manual_seed(0)
    model = SkyAwareModel(ModelConfig(**SMALL)).double()
    encoders = _EncodersCall(_PaddedEncoders(model.sky_encoder, model.building_encoder, model.sky), model)
    sky = _SkyOfEncoders(encoders, model.sky)
    photo = _photo(*PHOTOS[0], torch.Generator().manual_seed(1), dtype=torch.float64, device="cpu")
    l_s, l_b = encoders(*photo)
    held = encoders.sky[1]
    assert sky(l_s) is held
    again = sky(l_s)  # the held one is spent: the eager module
    assert again is not held
    torch.testing.assert_close(again, held, rtol=0, atol=0)
    other = l_s.detach().clone()
    torch.testing.assert_close(sky(other), model.sky(other), rtol=0, atol=0)


#: the image code's parts (l_sf, l_b) of the MLPs of these tests: 24 in all
CODE_DIMS = (16, 8)


def _mlp_case(n: int, generator: torch.Generator, **like):
    """(DC [n, 1, 3], features [n, 9], l_sf [1, 16], l_b [1, 8]) requiring gradients, and a
    cotangent [n, 1, 3]."""
    make = lambda *shape: torch.randn(*shape, generator=generator).to(**like).requires_grad_(True)  # noqa: E731
    return (make(n, 1, 3), make(n, 9), make(1, CODE_DIMS[0]), make(1, CODE_DIMS[1]),
            torch.randn(n, 1, 3, generator=generator).to(**like))


def test_mlp_graph_capacities_grow_by_sqrt_two_from_4096():
    """MLPGraphs.capacity: 4,096 rows up to 4,096 Gaussians, then steps of about sqrt(2) in
    multiples of 256, each the smallest of them that holds n."""
    caps = [MLPGraphs.capacity(n) for n in (1, 4096, 4097, 5888, 5889, 1_000_000)]
    assert caps[:5] == [4096, 4096, 5888, 5888, 8448]
    steps = [4096]
    while steps[-1] < 1_000_000:
        steps.append(MLPGraphs.capacity(steps[-1] + 1))
    assert caps[5] == steps[-1] and len(steps) == 17
    assert all(b % 256 == 0 and 1.40 < b / a < 1.45 for a, b in zip(steps, steps[1:]))


def test_mlp_graphs_run_the_graph_up_to_its_rows(monkeypatch):
    """MLPGraphs (on the CPU, through the emulated capture, float64): the eager bake before the
    capture and above the graph's rows, the graph at its rows and fewer (fed (DC, features,
    l_sf, l_b), the DC and features its row inputs), the same values either way; a second
    capture takes the first one's place; fits() holds from just over half the rows to all of
    them; code dims that are not the MLP's image code are refused."""
    emulate(monkeypatch)
    torch.manual_seed(0)
    mlp = AppearanceMLP(9, 24, 32).double()
    graphs = MLPGraphs(mlp, CODE_DIMS)
    g = torch.Generator().manual_seed(3)
    like = dict(device="cpu", dtype=torch.float64)
    case = _mlp_case(500, g, **like)[:4]
    before = graphs(*case)
    assert not graphs.captured and not graphs.fits(500)
    graphs.capture(500)
    graph = graphs._graph
    assert graphs.captured and graphs.rows == 500 and graphs.captures == 1
    assert [tuple(t.shape) for t in graph.inputs] == [(500, 1, 3), (500, 9), (1, 16), (1, 8)]
    assert graph.row_inputs == {0, 1}
    assert [graphs.fits(n) for n in (250, 251, 500, 501)] == [False, True, True, False]
    torch.testing.assert_close(graphs(*case), before, rtol=1e-12, atol=1e-12)
    fewer = _mlp_case(499, g, **like)[:4]
    torch.testing.assert_close(graphs(*fewer), bake_dc(mlp, *fewer), rtol=1e-12, atol=1e-12)
    assert graph.forward_graph.replays == 2
    more = _mlp_case(501, g, **like)[:4]
    torch.testing.assert_close(graphs(*more), bake_dc(mlp, *more), rtol=0, atol=0)
    assert graph.forward_graph.replays == 2
    graphs.capture(700)
    assert graphs.rows == 700 and graphs.captures == 2 and tuple(graphs._graph.inputs[0].shape) == (700, 1, 3)
    torch.testing.assert_close(graphs(*more), bake_dc(mlp, *more), rtol=1e-12, atol=1e-12)
    assert graphs._graph.forward_graph.replays == 1 and graph.forward_graph.replays == 2
    with pytest.raises(ValueError, match=r"code_dims \(16, 9\) do not add up to the MLP's image code of 24"):
        MLPGraphs(mlp, (16, 9))


def test_a_graphed_trainer_steps_as_the_eager_trainer_through_refines(synth_scene, monkeypatch):
    """A trainer of the method with its graphs (on the CPU, through the emulated capture) and one
    without, over steps whose refines change the Gaussians: the appearance graph (on a canvas of
    every training view, with the TV term) replayed once a step each way, the MLP graph captured at the
    first step at the capacity of its Gaussians and again only when a refine leaves them outside
    what it fits, replayed once a step; the same losses step for step to float32 rounding (the
    colour match sums over the zero-padded canvas, the MLP over padded rows)."""
    emulate(monkeypatch)
    monkeypatch.setattr(MLPGraphs, "SMALLEST", 16)  # small enough for the synthetic scene's refines to outgrow
    cfg = preset("fast").replace(iterations=8, max_side=24, refine_start=1, refine_stop=6, refine_every=2)
    assert cfg.loss.tv
    runs = []
    for graphed in (True, False):
        c = cfg.replace(cuda_graphs=graphed)
        trainer = Trainer(open_scene(synth_scene, c), c)
        assert sorted(trainer.graphs) == (["appearance", "baked_dc"] if graphed else [])
        losses, counts, captures, expected = [], [], 0, None
        for step in range(8):
            n = trainer.model.num_gaussians
            losses.append(trainer.train_step()["total"])
            if graphed:
                appearance, mlp = trainer.graphs["appearance"].encoders.graphed, trainer.graphs["baked_dc"]
                # one replay each way a step, after the one of its check at capture
                assert appearance.forward_graph.replays == appearance.backward_graph.replays == step + 2
                if expected is None or not expected // 2 < n <= expected:
                    expected, captures, since = MLPGraphs.capacity(n), captures + 1, 0
                since += 1
                assert mlp.rows == expected and mlp.captures == captures
                assert mlp._graph.forward_graph.replays == mlp._graph.backward_graph.replays == since
                counts.append(n)
        runs.append(losses)
        if graphed:
            assert len(set(counts)) > 1 and captures > 1, counts  # the refines changed the count and a capture followed
    torch.testing.assert_close(torch.tensor(runs[0]), torch.tensor(runs[1]), rtol=1e-5, atol=1e-7)


def test_parts_route_the_calls_inside_the_block_only():
    """SkyAwareModel.parts: the named part's calls go to the replacement inside the block, to the
    module outside it and after it; an unknown name is refused."""
    model = SkyAwareModel(ModelConfig(**SMALL))
    l_s = torch.zeros(1, 16)
    marker = torch.full((1, 6, 3, 16, 16), 0.25)
    with model.parts({"sky": lambda _: marker}):
        inside = model.appearance_from(l_s, torch.zeros(1, 16)).sky_cubemap
    outside = model.appearance_from(l_s, torch.zeros(1, 16)).sky_cubemap
    assert torch.equal(inside, marker)
    torch.testing.assert_close(outside, model.sky(l_s), rtol=0, atol=0)
    assert not torch.equal(outside, marker)
    with pytest.raises(ValueError, match="only 'encoders', 'sky', 'fine_sky', 'baked_dc', 'appearance' can be replaced"):
        with model.parts({"background": lambda *_: None}):
            pass


def test_capture_refuses_networks_off_cuda():
    with pytest.raises(ValueError, match="need the networks on a CUDA device"):
        capture_parts(SkyAwareModel(ModelConfig(**SMALL)))


def test_trainer_on_the_cpu_runs_the_eager_modules(synth_scene):
    cfg = preset("fast").replace(iterations=3, max_side=32)
    assert Trainer(open_scene(synth_scene, cfg), cfg).graphs == {}


def test_cuda_graphs_match_the_eager_modules_over_optimiser_steps(graph_device):
    """A step of Adam for each photo of PHOTOS (each a new size of the encoders' input) on a loss
    through the graphed encoders, sky and fine encoder, and the same steps on an eager copy, in
    float64 (no TF32, and rounding far below the tolerance, so that only the graphs' own mistakes
    could show): the loss, the gradients of every parameter, and the parameters after each step
    agree to 1e-10 (the graphs read the parameters that the optimiser updates in place)."""
    torch.manual_seed(0)
    graphed_model = SkyAwareModel(ModelConfig(**SMALL)).to(graph_device).double()
    eager_model = copy.deepcopy(graphed_model)
    parts = capture_parts(graphed_model)
    assert sorted(parts) == ["baked_dc", "encoders", "fine_sky", "sky"]
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in (graphed_model, eager_model)]
    like = dict(device=graph_device, dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    for step, (shape, columns) in enumerate(PHOTOS):
        photo = _photo(shape, columns, g, **like)
        gain = torch.rand(1, 3, 1, 1, **like) + 0.5
        weights = (torch.randn(1, 6, 3, 16, 16, **like), torch.randn(1, 32, **like), torch.randn(1, 16, **like))
        results = []
        def eager_encoders(p, s, b):
            return eager_model.sky_encoder(p, s), eager_model.building_encoder(p, b)
        for model, parts_of_step in ((graphed_model, (parts["encoders"], parts["sky"], parts["fine_sky"])),
                                     (eager_model, (eager_encoders, eager_model.sky, eager_model.fine_sky))):
            loss = _step_loss(*parts_of_step, photo, gain, weights)
            loss.backward()
            results.append((loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters()
                                            if p.grad is not None}))
        (loss_g, grads_g), (loss_e, grads_e) = results
        torch.testing.assert_close(loss_g, loss_e, rtol=1e-10, atol=1e-10)
        assert sorted(grads_g) == sorted(grads_e) and "building_encoder.features.0.weight" in grads_e
        for name in grads_e:
            err = float((grads_g[name] - grads_e[name]).abs().max())
            assert err <= 1e-10 * (1 + float(grads_e[name].abs().max())), f"{name}, step {step}: max abs diff {err:.3g}"
        for opt in opts:
            opt.step()
            opt.zero_grad(set_to_none=True)
        for (name, a), b in zip(graphed_model.named_parameters(), eager_model.parameters()):
            err = float((a.detach() - b.detach()).abs().max())
            assert err <= 1e-10, f"{name} after step {step}: max abs diff {err:.3g}"


def test_cuda_appearance_graph_matches_the_eager_forward_over_optimiser_steps(graph_device):
    """The appearance graph (capture_parts with a canvas) against SkyAwareModel.forward on an
    eager copy: a step of Adam for each photo of PHOTOS on a loss through every field of the
    Appearance, in float64 but for the cubemap lookup (float32 in both: its backward's atomic
    sums reorder), so the fields, the gradients and the parameters after each step agree to
    1e-5 of their scale; a wrong padding, a dropped gradient or a stale input would be off by
    far more."""
    torch.manual_seed(0)
    graphed_model = SkyAwareModel(ModelConfig(**SMALL)).to(graph_device).double()
    eager_model = copy.deepcopy(graphed_model)
    parts = capture_parts(graphed_model, canvas=(70, 95), tv=True)
    assert sorted(parts) == ["appearance", "baked_dc"]
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in (graphed_model, eager_model)]
    like = dict(device=graph_device, dtype=torch.float64)
    g = torch.Generator().manual_seed(2)

    def close(a, b, what):
        a, b = a.detach(), b.detach()
        err = float((a - b).abs().max())
        assert err <= 1e-5 * (1 + float(b.abs().max())), f"{what}: max abs diff {err:.3g}"

    for step, (shape, columns) in enumerate(PHOTOS):
        case = _appearance_case(shape, columns, g, **like)
        results = []
        for model, replace in ((graphed_model, {"appearance": parts["appearance"]}), (eager_model, {})):
            with model.parts(replace):
                app = model(*case[:3], sky_rays=case[3], columns=columns)
            if not replace:
                fields = {k: getattr(app, k).detach().clone() for k in FIELDS}
            else:
                graphed_fields = {k: getattr(app, k).detach().clone() for k in FIELDS}
                weights = {k: torch.randn(v.shape, generator=g).to(**like) for k, v in graphed_fields.items()}
            _appearance_loss(app, weights, model).backward()
            assert (app.sky_tv is not None) == bool(replace)
            results.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
        for k in FIELDS:
            close(graphed_fields[k], fields[k], f"{k}, step {step}")
        grads_g, grads_e = results
        assert sorted(grads_g) == sorted(grads_e) and "fine_sky.features.0.weight" in grads_e
        for name in grads_e:
            close(grads_g[name], grads_e[name], f"{name}, step {step}")
        for opt in opts:
            opt.step()
            opt.zero_grad(set_to_none=True)
        for (name, a), b in zip(graphed_model.named_parameters(), eager_model.parameters()):
            close(a, b, f"{name} after step {step}")


def _reachable(node) -> list:
    """Every autograd node reachable from ``node`` (itself included)."""
    seen, todo = [], [node]
    while todo:
        n = todo.pop()
        if n is None or any(n is m for m in seen):
            continue
        seen.append(n)
        todo.extend(f for f, _ in n.next_functions)
    return seen


def test_a_failed_appearance_capture_falls_back_to_the_parts_graphs(graph_device, monkeypatch):
    """Where the appearance graph cannot be captured (here its module raises as a refused
    capture does), capture_parts warns and gives the graph of each part instead, which run:
    the encoders' l_s is the eager encoder's."""
    torch.manual_seed(0)
    net = SkyAwareModel(ModelConfig(**SMALL)).to(graph_device)

    def refuse(self, *inputs):
        raise RuntimeError("operation not permitted when stream is capturing")

    monkeypatch.setattr(_PaddedAppearance, "forward", refuse)
    with pytest.warns(RuntimeWarning, match="appearance failed .*not permitted.*a graph each"):
        parts = capture_parts(net, canvas=(70, 95), tv=True)
    assert sorted(parts) == ["baked_dc", "encoders", "fine_sky", "sky"]
    photo = _photo((40, 57), slice(None), torch.Generator().manual_seed(0), device=graph_device, dtype=torch.float32)
    l_s, _ = parts["encoders"](*photo)
    torch.testing.assert_close(l_s, net.sky_encoder(photo[0], photo[1]), rtol=1e-5, atol=1e-6)


def test_graph_check_finds_a_replay_that_differs_from_its_module(graph_device):
    """GraphedModule.check: a replay that agrees passes and leaves no gradient set; once the
    module computes something else than what was captured (a host constant the graph baked in),
    the check names the output that differs."""
    class Scaled(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin, self.k = torch.nn.Linear(3, 2), 2.0

        def forward(self, x):
            return self.lin(x) * self.k

    module = Scaled().to(graph_device)
    graphed = GraphedModule(module, (torch.zeros(4, 3, device=graph_device),))
    x = torch.rand(4, 3, device=graph_device)
    graphed.check(module, (x,))
    assert all(p.grad is None for p in module.parameters())
    module.k = 3.0
    with pytest.raises(RuntimeError, match="Scaled differs from the module in output 0"):
        graphed.check(module, (x,))


def test_an_output_the_loss_leaves_out_gets_a_zero_cotangent_once(graph_device):
    """A graphed module of two outputs whose loss reads both at one step and one of them at the
    next two: the parameters' gradients are the eager module's at each (the other output's
    cotangent made zero, none of the last step's left), and the zero fill runs once, not at every
    such step (no op of the replay's own backward but the copy of the cotangent given)."""
    class Two(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(3, 4)

        def forward(self, x):
            y = self.lin(x)
            return y.sin(), y * 2.0

    torch.manual_seed(0)
    module = Two().to(graph_device).double()
    like = dict(device=graph_device, dtype=torch.float64)
    graphed = GraphedModule(module, (torch.zeros(5, 3, **like),))
    x = torch.rand(5, 3, **like)
    w = [torch.randn(5, 4, **like) for _ in range(2)]
    for step, both in enumerate((True, False, False)):
        a, b = graphed(x)
        loss = (a * w[0]).sum() + ((b * w[1]).sum() if both else 0.0)
        ops = _OpNames()
        with ops:
            loss.backward()
        ea, eb = module(x)
        expected = torch.autograd.grad((ea * w[0]).sum() + ((eb * w[1]).sum() if both else 0.0),
                                       list(module.parameters()))
        for p, e in zip(module.parameters(), expected):
            torch.testing.assert_close(p.grad, e, rtol=1e-12, atol=1e-12, msg=f"step {step}")
            p.grad = None
        assert ("aten.zero_.default" in ops.names) == (step == 1), (step, ops.names)


class _OpNames(TorchDispatchMode):
    """The names of the aten ops run under it."""

    def __init__(self):
        super().__init__()
        self.names = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.names.append(str(func))
        return func(*args, **(kwargs or {}))


def test_graphed_parameters_get_their_gradients_without_autograd_nodes(graph_device):
    """The graphed neural sky (GraphedModule): no parameter of it is an input of the replay's
    autograd graph (no AccumulateGrad node of one is reachable from the output), yet after the
    backward each holds the eager module's gradient to 1e-10 (float64), and a parameter whose
    .grad was already set (as a parameter the step also uses outside the graph) gets the graph's
    gradient added to it; also where the input requires no gradient."""
    torch.manual_seed(0)
    model = SkyAwareModel(ModelConfig(**SMALL)).to(graph_device).double()
    eager = copy.deepcopy(model)
    like = dict(device=graph_device, dtype=torch.float64)
    sky = GraphedModule(model.sky, (torch.zeros(1, 16, **like, requires_grad=True),))
    l_s = torch.randn(1, 16, **like, requires_grad=True)
    weight = torch.randn(1, 6, 3, 16, 16, **like)
    cube = sky(l_s)
    leaves = [n.variable for n in _reachable(cube.grad_fn) if type(n).__name__ == "AccumulateGrad"]
    assert len(leaves) == 2 and any(v is l_s for v in leaves)  # l_s, and the replay's anchor
    assert not any(v is p for v in leaves for p in model.parameters())
    first = next(model.sky.parameters())
    first.grad = torch.ones_like(first)
    (cube * weight).sum().backward()
    (eager.sky(l_s.detach()) * weight).sum().backward()
    pairs = list(zip(model.sky.named_parameters(), eager.sky.parameters()))
    assert len(pairs) > 4 and all(p.grad is not None for (_, p), _ in pairs)
    for (name, p), q in pairs:
        expected = q.grad + (1.0 if p is first else 0.0)
        torch.testing.assert_close(p.grad, expected, rtol=1e-10, atol=1e-10, msg=name)
    # an input that requires no gradient (as the encoders' photos): the parameters still get theirs
    for m in (model, eager):
        m.zero_grad(set_to_none=True)
    cube = sky(l_s.detach())
    assert cube.requires_grad
    (cube * weight).sum().backward()
    (eager.sky(l_s.detach()) * weight).sum().backward()
    for (name, p), q in pairs:
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-10, atol=1e-10, msg=name)


def test_cuda_mlp_graph_matches_the_eager_mlp_over_optimiser_steps(graph_device):
    """MLPGraphs captured at 5,000 rows, through five Adam steps, against an eager copy, in
    float64: the baked DC, the gradients of the DC, features, l_sf, l_b and every weight, and
    the weights after each step, to 1e-10, at 5,000 Gaussians and fewer (through the graph, the
    rows past them zero, also after a call of more) and at 5,001 (eager)."""
    torch.manual_seed(0)
    mlp = AppearanceMLP(9, 24, 32).to(graph_device).double()
    with torch.no_grad():
        mlp.body[-1].weight.normal_()  # a last layer of full scale, so that every gradient is large
    eager = copy.deepcopy(mlp)
    graphs = MLPGraphs(mlp, CODE_DIMS)
    graphs.capture(5000)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in (mlp, eager)]
    g = torch.Generator().manual_seed(4)
    via_graph = []
    for step, n in enumerate((5000, 4999, 3000, 5001, 4000)):
        *inputs, cotangent = _mlp_case(n, g, device=graph_device, dtype=torch.float64)
        results = []
        for model, call in ((mlp, graphs), (eager, functools.partial(bake_dc, eager))):
            x = [t.detach().clone().requires_grad_(True) for t in inputs]
            out = call(*x)
            if call is graphs:  # a replay's output lies on the graph's static buffer
                via_graph.append(out.untyped_storage().data_ptr()
                                 == graphs._graph.outputs[0].untyped_storage().data_ptr())
            (out * cotangent).sum().backward()
            results.append((out.detach().clone(), [t.grad for t in x], [p.grad.clone() for p in model.parameters()]))
        (out_g, in_g, w_g), (out_e, in_e, w_e) = results
        torch.testing.assert_close(out_g, out_e, rtol=1e-10, atol=1e-10)
        for a, b in zip([*in_g, *w_g], [*in_e, *w_e]):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10, msg=f"step {step}, {n} Gaussians")
        for opt in opts:
            opt.step()
            opt.zero_grad(set_to_none=True)
        for a, b in zip(mlp.parameters(), eager.parameters()):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    assert via_graph == [True, True, True, False, True] and graphs.captures == 1


def _first_step_gradients(trainer: Trainer) -> dict[str, torch.Tensor]:
    """Every parameter's gradient in the trainer's first step, as its guard reads them (before
    any optimiser)."""
    seen = {}
    probe = trainer.guard.probe

    def record(loss, named):
        seen.update({n: p.grad.clone() for n, p in named if p.grad is not None})
        # laid out as their parameters, as the fused Adam's CUDA kernel takes them (its CPU one does not check)
        moved = [n for n, p in named if p.grad is not None and p.grad.stride() != p.stride()]
        assert moved == [], f"gradients in another layout than their parameters': {moved}"
        return probe(loss, named)

    trainer.guard.probe = record
    trainer.train_step()
    return seen


def test_a_trainer_with_cuda_graphs_steps_as_one_without(graph_device, synth_scene):
    """The first method step with the graphs and without, from the same seed: every
    parameter's gradient agrees to a relative (L2) error of 1e-3, and each lies in its
    parameter's layout (the fused Adam's CUDA kernel takes no other). Float32 on the GPU: the
    rasteriser's and the cubemap lookup's atomic sums and cuDNN's TF32 convolutions reorder and
    round, so the two are not bit-equal; a graph that dropped or mixed up a gradient would be
    off by about 1. The float64 test above checks the graphs to 1e-10."""
    cfg = preset("fast").replace(iterations=5, max_side=32)
    grads = []
    for graphs in (True, False):
        c = cfg.replace(cuda_graphs=graphs)
        trainer = Trainer(open_scene(synth_scene, c), c, graph_device)
        assert bool(trainer.graphs) == graphs
        grads.append(_first_step_gradients(trainer))
    with_graphs, without = grads
    assert sorted(with_graphs) == sorted(without)
    assert {"means", "sky.implicit", "fine_sky.head.weight", "building_encoder.head.weight",
            "sky_encoder.head.weight", "sky_encoder.features.0.weight", "appearance_mlp.gaussian_in.weight",
            "features"} <= set(without)
    errors = {n: float((with_graphs[n] - g).norm() / g.norm().clamp_min(1e-30)) for n, g in without.items()}
    worst = max(errors, key=errors.get)
    assert errors[worst] < 1e-3, f"relative L2 error of the gradient of {worst}: {errors[worst]:.3g}; all: {errors}"
