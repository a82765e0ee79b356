"""DefaultStrategy on tiny scenes rendered with warpsky.rasterize on the CPU (32 x 24 pixels)."""

import io
import math

import torch
from torch import nn

import warpsky
from gaussian_scenes import random_scene
from warpsky.strategy import DefaultStrategy

W, H = 32, 24
LRS = {"means": 0.01, "quats": 0.01, "scales": 0.02, "opacities": 0.05, "colors": 0.03}
TARGET_SCENE = random_scene(n=60, width=W, height=H, seed=1)


def target_image():
    with torch.no_grad():
        return warpsky.rasterize(*TARGET_SCENE.args())[0]


def make_params(n, seed, **scene_kwargs):
    """Parameters (log-scales, opacity logits, RGB colours) of a random scene, one Adam each."""
    s = random_scene(n=n, width=W, height=H, seed=seed, **scene_kwargs)
    params = nn.ParameterDict({"means": s.means, "quats": s.quats, "scales": s.scales.log(),
                               "opacities": torch.logit(s.opacities), "colors": s.colors})
    return params, {k: torch.optim.Adam([p], lr=LRS[k]) for k, p in params.items()}


def render(params, **kwargs):
    return warpsky.rasterize(params["means"], params["quats"], params["scales"].exp(),
                             torch.sigmoid(params["opacities"]),
                             params["colors"], TARGET_SCENE.viewmat, TARGET_SCENE.K, W, H, validate=False, **kwargs)


def forward_backward(strategy, params, opts, state, step, target):
    """Render, L1 loss, backward, Adam step; returns (info, loss). step_post_backward is the caller's."""
    rgb, _, info = render(params, absgrad=strategy.absgrad)
    info.update(width=W, height=H)   # the meta dict itself: backward writes means2d_absgrad into it
    strategy.step_pre_backward(params, opts, state, step, info)
    loss = (rgb - target).abs().mean()
    loss.backward()
    for opt in opts.values():
        opt.step()
        opt.zero_grad(set_to_none=True)
    return info, float(loss.detach())


def ndc_grad_norm(info, grad):
    """The hand-made statistic: |pixel gradient * (W/2, H/2)| on visible Gaussians, else 0."""
    visible = info["radii"] > 0
    return torch.where(visible, (grad * torch.tensor([W / 2, H / 2])).norm(dim=-1), 0.0), visible.float()


def test_refine_counts_match_hand_computation():
    params, opts = make_params(20, seed=2)
    with torch.no_grad():
        params["means"][0] = torch.tensor([0.6, -0.8, -8.0])          # behind the camera: never visible
        params["opacities"][[3, 7, 11]] = math.log(0.003 / 0.997)       # below prune_opa
    strategy = DefaultStrategy(scene_scale=18.0, grow_grad2d=0.005, refine_start=0, refine_every=3, reset_every=1000,
                               prune_hook=lambda p, st, step: st["sky"] > 0)
    state = strategy.initialize_state(params)
    sky = torch.zeros(20)
    sky[[5, 6, 14]] = 1.0
    state["sky"] = sky.clone()                                          # a caller's per-Gaussian statistic
    target, grad_sum, count = target_image(), torch.zeros(20), torch.zeros(20)
    for step in (1, 2, 3):
        info, _ = forward_backward(strategy, params, opts, state, step, target)
        g, seen = ndc_grad_norm(info, info["means2d"].grad)
        grad_sum, count = grad_sum + g, count + seen
        before = {k: p.detach().clone() for k, p in params.items()}
        counts = strategy.step_post_backward(params, opts, state, step, info,
                                             generator=torch.Generator().manual_seed(0))
        if step < 3:
            assert counts == {"duplicated": 0, "split": 0, "pruned": 0}
            torch.testing.assert_close(state["grad2d"], grad_sum)
            assert torch.equal(state["count"], count)

    unseen = [0, 3, 7, 11]   # behind the camera, or too faint to reach alpha 1/255 anywhere (culled)
    assert count.tolist() == [0.0 if i in unseen else 3.0 for i in range(20)]
    mean = grad_sum / count.clamp_min(1)
    high = mean > 0.005
    small = before["scales"].exp().amax(-1) <= 0.01 * 18.0
    clone, spread = high & small, high & ~small
    assert 0 < int(clone.sum()) and 0 < int(spread.sum()) and int(high.sum()) < 20, "both kinds of growth, not all"
    copies = 1 + (clone | spread).long()                                # rows each Gaussian has after growth
    low = torch.sigmoid(before["opacities"]) < 0.005
    assert int(low.sum()) == 3
    expected = {"duplicated": int(clone.sum()), "split": int(spread.sum()),
                "pruned": int(copies[low | (sky > 0)].sum())}
    assert expected["pruned"] > int((low | (sky > 0)).sum()), "a pruned Gaussian that grew: its copy goes too"
    assert counts == expected
    n = 20 + expected["duplicated"] + expected["split"] - expected["pruned"]
    assert all(p.shape[0] == n for p in params.values())
    assert state["grad2d"].shape == (n,) and float(state["grad2d"].abs().sum()) == 0.0
    assert state["count"].shape == (n,) and float(state["count"].sum()) == 0.0
    assert state["sky"].shape == (n,) and float(state["sky"].sum()) == 0.0, "sky-marked rows and their copies are gone"
    assert state["step"] == 3


def test_cap_keeps_the_highest_gradient_candidates():
    params, opts = make_params(20, seed=2)
    cap = 23
    strategy = DefaultStrategy(scene_scale=18.0, grow_grad2d=0.002, prune_opa=0.0, refine_start=0, refine_every=3,
                               reset_every=1000, cap_max=cap)
    state = strategy.initialize_state(params)
    state["id"] = torch.arange(20.0)
    target, grad_sum, count = target_image(), torch.zeros(20), torch.zeros(20)
    for step in range(1, 10):
        info, _ = forward_backward(strategy, params, opts, state, step, target)
        if step <= 3:
            g, seen = ndc_grad_norm(info, info["means2d"].grad)
            grad_sum, count = grad_sum + g, count + seen
        counts = strategy.step_post_backward(params, opts, state, step, info)
        assert params["means"].shape[0] <= cap and counts["pruned"] == 0
        if step == 3:
            mean = grad_sum / count.clamp_min(1)
            assert int((mean > 0.002).sum()) > 3, "more candidates than room"
            assert counts["duplicated"] + counts["split"] == 3 and params["means"].shape[0] == cap
            grown = sorted(i for i in range(20) if int((state["id"] == i).sum()) == 2)
            assert grown == sorted(mean.argsort(descending=True)[:3].tolist())
    assert params["means"].shape[0] == cap


def test_opacity_reset_sets_every_opacity_to_the_value():
    params, opts = make_params(20, seed=2)
    strategy = DefaultStrategy(refine_start=100, reset_every=4, reset_value=0.01)
    state, target = strategy.initialize_state(params), target_image()
    for step in range(1, 5):
        info, _ = forward_backward(strategy, params, opts, state, step, target)
        if step == 4:
            assert float(torch.sigmoid(params["opacities"].detach()).min()) > 0.01
        strategy.step_post_backward(params, opts, state, step, info)
    torch.testing.assert_close(torch.sigmoid(params["opacities"].detach()), torch.full((20,), 0.01))
    assert float(opts["opacities"].state[params["opacities"]]["exp_avg"].abs().sum()) == 0.0


def test_too_large_gaussians_are_pruned_after_the_first_reset():
    params, opts = make_params(20, seed=2)
    strategy = DefaultStrategy(scene_scale=18.0, grow_grad2d=math.inf, prune_scale3d=0.01, refine_start=0,
                               refine_every=3, reset_every=2)
    state, target = strategy.initialize_state(params), target_image()
    for step in (1, 2, 3):
        info, _ = forward_backward(strategy, params, opts, state, step, target)
        largest = params["scales"].detach().exp().amax(-1)
        faintest = float(torch.sigmoid(params["opacities"].detach()).min())
        counts = strategy.step_post_backward(params, opts, state, step, info)
    assert faintest > strategy.prune_opa, "after the reset (to 0.01) no Gaussian is pruned for its opacity"
    too_large = int((largest > 0.01 * 18.0).sum())
    assert 0 < too_large < 20 and counts == {"duplicated": 0, "split": 0, "pruned": too_large}
    assert params["means"].shape[0] == 20 - too_large


def test_absgrad_mode_accumulates_absolute_gradients():
    params, opts = make_params(20, seed=2)
    plain, absolute = DefaultStrategy(), DefaultStrategy(absgrad=True)
    state_plain, state_abs = plain.initialize_state(params), absolute.initialize_state(params)
    info, _ = forward_backward(absolute, params, opts, state_abs, 1, target_image())
    absolute.step_post_backward(params, opts, state_abs, 1, info)
    plain.step_post_backward(params, opts, state_plain, 1, info)
    torch.testing.assert_close(state_abs["grad2d"], ndc_grad_norm(info, info["means2d_absgrad"])[0])
    torch.testing.assert_close(state_plain["grad2d"], ndc_grad_norm(info, info["means2d"].grad)[0])
    assert bool((state_abs["grad2d"] >= state_plain["grad2d"] - 1e-7).all())
    assert float((state_abs["grad2d"] - state_plain["grad2d"]).max()) > 0.0


def test_state_round_trips_through_a_checkpoint():
    params, opts = make_params(20, seed=2)
    strategy = DefaultStrategy()
    state = strategy.initialize_state(params)
    info, _ = forward_backward(strategy, params, opts, state, 7, target_image())
    strategy.step_post_backward(params, opts, state, 7, info)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    restored = torch.load(buffer)
    assert restored.keys() == state.keys() and restored["step"] == 7
    assert torch.equal(restored["grad2d"], state["grad2d"]) and torch.equal(restored["count"], state["count"])
    assert float(state["grad2d"].sum()) > 0.0


def fit(strategy, steps=150):
    """150 Adam steps from 8 large Gaussians towards the 60-Gaussian target; (final L1, N, first L1)."""
    params, opts = make_params(8, seed=3, scale_range=(0.1, 0.3))
    state, target = strategy.initialize_state(params), target_image()
    generator = torch.Generator().manual_seed(0)
    for step in range(steps):
        info, loss = forward_backward(strategy, params, opts, state, step, target)
        first = loss if step == 0 else first
        strategy.step_post_backward(params, opts, state, step, info, generator=generator)
        assert params["means"].shape[0] <= strategy.cap_max
    with torch.no_grad():
        final = float((render(params)[0] - target).abs().mean())
    return final, params["means"].shape[0], first


def test_densification_fits_what_a_fixed_set_cannot():
    options = dict(scene_scale=1.5, grow_grad2d=0.002, grow_scale3d=0.05, refine_start=10, refine_every=10,
                   refine_stop=120, reset_every=10_000, cap_max=150)
    dense_loss, dense_n, first = fit(DefaultStrategy(**options))
    fixed_loss, fixed_n, _ = fit(DefaultStrategy(**{**options, "refine_stop": 0}))
    assert fixed_n == 8 and dense_n == 150, "densification grows the set up to the cap"
    assert first > 0.1 and fixed_loss > 0.03, "the target is not reachable with 8 Gaussians"
    assert dense_loss < 0.01 and dense_loss < 0.2 * fixed_loss


def test_a_batch_counts_each_camera_as_one_step():
    """Two cameras whose loss is averaged (n_cameras 2): each adds its own visible step and its
    single-camera gradient (the batch mean's gradient times 2), as two one-camera steps would;
    ``all_reduce`` sums the step's statistics before they are added (here: a second process that
    rendered the same two cameras)."""
    params, opts = make_params(20, seed=2)
    strategy = DefaultStrategy()
    targets = [target_image(), torch.zeros(H, W, 3)]

    def losses(scale):
        infos, expected, seen = [], 0.0, 0.0
        for target in targets:
            rgb, _, info = render(params)
            info.update(width=W, height=H, n_cameras=round(1 / scale))
            strategy.step_pre_backward(params, opts, None, 1, info)
            ((rgb - target).abs().mean() * scale).backward()
            grad, visible = ndc_grad_norm(info, info["means2d"].grad / scale)
            infos, expected, seen = infos + [info], expected + grad, seen + visible
        return infos, expected, seen

    infos, expected, seen = losses(0.5)
    state = strategy.initialize_state(params)
    strategy.step_post_backward(params, opts, state, 1, infos)
    torch.testing.assert_close(state["grad2d"], expected)
    assert torch.equal(state["count"], seen) and float(seen.max()) == 2.0

    twice = strategy.initialize_state(params)
    strategy.step_post_backward(params, opts, twice, 1, infos, all_reduce=lambda t: t.mul_(2))
    torch.testing.assert_close(twice["grad2d"], 2 * expected)
    assert torch.equal(twice["count"], 2 * seen)


class RetainingAlways(DefaultStrategy):
    """DefaultStrategy as it was before it stopped keeping the screen-space gradient after
    refine_stop: kept on every step."""

    def step_pre_backward(self, params, optimizers, state, step, info):
        info["means2d"].retain_grad()


def test_steps_after_refine_stop_keep_no_statistics_and_train_alike():
    """After refine_stop no step keeps the screen-space gradient (a copy of it in each backward)
    and the statistics stay as they were; Gaussians trained through refine_stop (with refines
    before it) equal bit for bit those of a strategy that keeps the gradient on every step."""
    options = dict(scene_scale=1.5, grow_grad2d=0.002, grow_scale3d=0.05, refine_start=4, refine_every=5,
                   refine_stop=20, reset_every=10_000)
    trained = []
    for strategy in (DefaultStrategy(**options), RetainingAlways(**options)):
        params, opts = make_params(8, seed=3, scale_range=(0.1, 0.3))
        state, target, generator = strategy.initialize_state(params), target_image(), torch.Generator().manual_seed(0)
        for step in range(30):
            info, _ = forward_backward(strategy, params, opts, state, step, target)
            kept = info["means2d"].retains_grad
            assert kept == (strategy.collects(step) or isinstance(strategy, RetainingAlways)), step
            before = state["grad2d"].clone(), state["count"].clone()
            strategy.step_post_backward(params, opts, state, step, info, generator=generator)
            if step >= options["refine_stop"]:
                assert torch.equal(state["grad2d"], before[0]) and torch.equal(state["count"], before[1])
        assert float(state["count"].sum()) > 0.0 and state["step"] == 29
        trained.append(params)
    ours, theirs = trained
    assert ours["means"].shape[0] > 8, "the refines before refine_stop grew the set"
    for k in ours:
        assert torch.equal(ours[k], theirs[k]), k
