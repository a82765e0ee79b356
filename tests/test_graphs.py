"""The training step's CUDA graphs of the neural sky and the fine sky encoder
(warpsky/train/graphs.py): the same values and gradients as the eager modules, over optimiser
steps, and the eager modules everywhere outside the trainer's appearance."""

import copy

import pytest
import torch

from warpsky.config import ModelConfig, preset
from warpsky.models import SkyAwareModel
from warpsky.run_folder import open_scene
from warpsky.train.graphs import capture_sky_parts
from warpsky.train.loop import Trainer

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="CUDA graphs need a CUDA device; none here")

SMALL = dict(embedding_dim=16, encoder_input_size=64, encoder_channels=(8, 16), cubemap_channels=4, cubemap_size=16,
             sky_hidden=32, fine_sky_input_size=16, fine_sky_channels=(8, 16), fine_sky_dim=16, appearance_hidden=32)


def _sky_loss(sky, fine, l_s: torch.Tensor, gain: torch.Tensor, weights: tuple[torch.Tensor, torch.Tensor]):
    """A loss through both parts as the step chains them: the sky, scaled by a gain, into the fine
    encoder."""
    cube = sky(l_s)
    l_sf = fine(l_s, cube * gain)
    return (cube * weights[0]).sum() + (l_sf * weights[1]).sum()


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
    with pytest.raises(ValueError, match="only 'sky' and 'fine_sky'"):
        with model.parts({"background": lambda *_: None}):
            pass


def test_capture_refuses_networks_off_cuda():
    with pytest.raises(ValueError, match="need the networks on a CUDA device"):
        capture_sky_parts(SkyAwareModel(ModelConfig(**SMALL)))


def test_trainer_on_the_cpu_runs_the_eager_modules(synth_scene):
    cfg = preset("fast").replace(iterations=3, max_side=32)
    assert Trainer(open_scene(synth_scene, cfg), cfg).graphs == {}


@needs_cuda
def test_graphs_match_the_eager_modules_over_optimiser_steps():
    """Three steps of Adam on a loss through the graphed sky and fine encoder, and the same steps
    on an eager copy: the loss, the gradients of every parameter and of l_s, and the parameters
    after each step agree to float32 rounding (the graphs read the parameters that the optimiser
    updates in place)."""
    torch.manual_seed(0)
    graphed_model = SkyAwareModel(ModelConfig(**SMALL)).cuda()
    eager_model = copy.deepcopy(graphed_model)
    parts = capture_sky_parts(graphed_model)
    assert sorted(parts) == ["fine_sky", "sky"]
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in (graphed_model, eager_model)]
    for step in range(3):
        l_s = torch.randn(1, 16, device="cuda")
        gain = torch.rand(1, 3, 1, 1, device="cuda") + 0.5
        weights = (torch.randn(1, 6, 3, 16, 16, device="cuda"), torch.randn(1, 32, device="cuda"))
        results = []
        for model, sky, fine in ((graphed_model, parts["sky"], parts["fine_sky"]),
                                 (eager_model, eager_model.sky, eager_model.fine_sky)):
            x = l_s.clone().requires_grad_(True)
            loss = _sky_loss(sky, fine, x, gain, weights)
            loss.backward()
            results.append((loss.detach(), x.grad, {n: p.grad.clone() for n, p in model.named_parameters()
                                                    if p.grad is not None}))
        (loss_g, ls_g, grads_g), (loss_e, ls_e, grads_e) = results
        torch.testing.assert_close(loss_g, loss_e, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(ls_g, ls_e, rtol=1e-5, atol=1e-6)
        assert sorted(grads_g) == sorted(grads_e) and len(grads_e) > 0
        for name in grads_e:
            torch.testing.assert_close(grads_g[name], grads_e[name], rtol=1e-5, atol=1e-6, msg=f"{name}, step {step}")
        for opt in opts:
            opt.step()
            opt.zero_grad(set_to_none=True)
        for (name, a), b in zip(graphed_model.named_parameters(), eager_model.parameters()):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=f"{name} after step {step}")


@needs_cuda
def test_a_trainer_with_graphs_trains_as_one_without(synth_scene):
    """Five method steps on cuda with the graphs and five without, from the same seed: the same
    parameters after them, to float32 rounding (the trainer's TV term adds T_sky's gradient to the
    graphed sky's; the eager ones are the reference)."""
    cfg = preset("fast").replace(iterations=5, max_side=32)
    runs = []
    for graphs in (True, False):
        c = cfg.replace(cuda_graphs=graphs)
        trainer = Trainer(open_scene(synth_scene, c), c, "cuda")
        assert bool(trainer.graphs) == graphs
        for _ in range(5):
            trainer.train_step()
        runs.append(trainer)
    with_graphs, without = runs
    for (name, a), b in zip(with_graphs.model.networks.named_parameters(), without.model.networks.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=name)
    for name, p in with_graphs.model.params.items():
        torch.testing.assert_close(p, without.model.params[name], rtol=1e-4, atol=1e-5, msg=name)
