"""End-to-end CPU training on the generated scene, the baseline switch and bad input."""

import dataclasses
import json
import math
import shutil

import pytest
import torch

from warpsky.config import RunConfig, TrainConfig, as_baseline, preset
from warpsky.data.scene import SceneError
from warpsky.eval import evaluate_views
from warpsky.metrics import summarize
from warpsky.model import scene_extent
from warpsky.ops.cubemap import cubemap_lookup
from warpsky.run_folder import RUN_VERSION, RunFolderError, open_scene
from warpsky.train.driver import train
from warpsky.train.gaussians import exponential_lr, init_gaussians, nearest_neighbour_distance
from warpsky.train.loop import Trainer

#: Test-view PSNR [dB] against the clean truth that STEPS fast-preset steps must exceed. Measured
#: on this scene (2 cores, 2026-12-13): 11.3 dB before training, 14.5 dB after 100 steps (15.4 dB
#: after 150). 12.5 dB is 1.2 dB above the start and 2 dB below the measured value, so a loop that
#: does not learn fails and float-order differences between machines do not.
#: held-out PSNR [dB] the short run must pass, and by how much it must beat the untrained model
#: (whose sky colour already matches each photo's: 14.7 dB measured, 17.4 after the run, 2026-12-15)
PSNR_THRESHOLD = 16.0
PSNR_GAIN = 2.0
STEPS = 100


@pytest.fixture(scope="module")
def trained(synth_scene, tmp_path_factory):
    cfg = preset("fast").replace(iterations=STEPS)
    run = tmp_path_factory.mktemp("runs") / "method"
    trainer, interrupted = train(synth_scene, run, cfg, preset="fast", progress=False)
    return run, trainer, interrupted


def test_training_raises_psnr_above_threshold(synth_scene, trained):
    run, trainer, interrupted = trained
    assert not interrupted and trainer.step == STEPS
    fresh = Trainer(open_scene(synth_scene, trainer.cfg), trainer.cfg)
    ids = trainer.scene.indices("test")
    psnr = lambda t: summarize(evaluate_views(t.model, map(t.view, ids), t.scene.root))["psnr"]  # noqa: E731
    before, after = psnr(fresh), psnr(trainer)
    assert after > PSNR_THRESHOLD and after - before > PSNR_GAIN, (before, after)
    assert (run / "config.json").is_file() and (run / "checkpoints" / "last.pt").is_file()
    rows = (run / "metrics.jsonl").read_text().splitlines()
    assert len(rows) == STEPS // trainer.cfg.train.log_every


def test_embeddings_vary_across_photos_after_training(trained):
    """The sky embedding still tells the photos apart after the short run: spread across the
    training photos (std per dimension, mean) 0.10 measured (2026-12-13), 6e-4 with the paper's
    L_md on (the collapse that made every photo look alike, docs/results.md); 0.01 between."""
    _, trainer, _ = trained
    with torch.no_grad():
        l_s = torch.stack([trainer.model.view_appearance(v).l_s[0] for v in map(trainer.view, trainer.train_ids)])
    assert float(l_s.std(0).mean()) > 0.01


def test_baseline_disables_sky_appearance_and_masks(synth_scene, tmp_path):
    cfg = as_baseline(preset("fast").replace(iterations=3))
    assert cfg.train.baseline and not cfg.model.sky_module
    assert not (cfg.loss.pseudo_masks or cfg.loss.mutual_distillation or cfg.loss.tv or cfg.loss.opaque_static)
    # a copy of the scene without masks trains as the baseline, and is refused by the method
    bare = tmp_path / "bare"
    shutil.copytree(synth_scene, bare, ignore=shutil.ignore_patterns("masks"))
    with pytest.raises(SceneError, match="masks"):
        Trainer(open_scene(bare, preset("fast")), preset("fast"))
    trainer = Trainer(open_scene(bare, cfg), cfg)
    assert trainer.model.networks is None and trainer.model_optimizer is None and not trainer.model.has_sky
    assert "features" not in trainer.model.params
    row = trainer.train_step()
    assert set(row) >= {"l1", "dssim", "total"} and not {"opacity", "tv", "md"} & set(row)
    view = trainer.view(trainer.train_ids[0])
    assert "transient" not in view and "sky" not in view
    with torch.no_grad():
        out = trainer.model.render(view, None)
    # no sky: the image is the premultiplied Gaussian colour over black, alpha the coverage
    assert out["image"].shape == (view["height"], view["width"], 3)
    assert (out["image"] <= out["alpha"] + 1e-5).all()


def test_model_learning_rates_decay_over_the_run(synth_scene):
    """The networks' and T_sky's rates start at lr_model / lr_sky_texels and fall log-linearly to
    lr_model_decay of themselves at the last step; a step leaves them in the optimizer."""
    cfg = preset("fast").replace(iterations=10, lr_model_decay=0.01)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    t = cfg.train
    assert trainer.model_lrs(0) == pytest.approx([t.lr_model, t.lr_sky_texels])
    assert trainer.model_lrs(5) == pytest.approx([0.1 * t.lr_model, 0.1 * t.lr_sky_texels])
    assert trainer.model_lrs(10) == pytest.approx([0.01 * t.lr_model, 0.01 * t.lr_sky_texels])
    for _ in range(3):
        trainer.train_step()
    # the step that ran as step 2 set its rates
    assert [g["lr"] for g in trainer.model_optimizer.param_groups] == pytest.approx(trainer.model_lrs(2))


def test_the_model_renders_the_sh_degree_of_the_step(synth_scene):
    """One more SH band every sh_degree_interval steps, on the model the trainer renders, also
    after a state is restored."""
    cfg = preset("fast").replace(iterations=5, max_side=32, sh_degree=2, sh_degree_interval=2)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    degrees = [trainer.model.sh_degree]
    for _ in range(5):
        trainer.train_step()
        degrees.append(trainer.model.sh_degree)
    assert degrees == [0, 0, 1, 1, 2, 2]
    assert trainer.model.params["shN"].shape[1] == 8  # every band is a parameter from the start
    state = trainer.state_dict()
    fresh = Trainer(trainer.scene, cfg)
    fresh.load_state_dict(state)
    assert (fresh.step, fresh.model.sh_degree) == (5, 2)


def test_appearance_crop_reads_a_seeded_window_of_columns(synth_scene, monkeypatch):
    """With appearance_crop c each step's appearance reads round(U[c, 1] width) adjacent columns
    (off: all), the same windows again for the same seed and steps, from the host alone."""
    cfg = preset("fast").replace(iterations=6, max_side=32, appearance_crop=0.5)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    width = trainer.view(trainer.train_ids[0])["width"]
    seen = []
    read = trainer.model.view_appearance
    monkeypatch.setattr(trainer.model, "view_appearance",
                        lambda v, **kw: seen.append(kw["columns"].indices(v["width"])) or read(v, **kw))
    for _ in range(6):
        trainer.train_step()
    assert len(seen) == 6 and len(set(seen)) > 1
    for start, stop, step in seen:
        assert step == 1 and 0 <= start < stop <= width and round(0.5 * width) <= stop - start <= width
    # a trainer of the same seed at the same steps draws the same windows
    again = Trainer(trainer.scene, cfg)
    windows = []
    for step in range(6):
        again.step = step
        windows.append(again._appearance_columns(width, 0).indices(width))
    assert windows == seen
    off = Trainer(trainer.scene, cfg.replace(appearance_crop=1.0))
    assert off._appearance_columns(width, 0) == slice(None)
    with pytest.raises(ValueError, match="appearance_crop must be in"):
        TrainConfig(appearance_crop=0.0)


@pytest.mark.parametrize("lr_pose,match", [(0.0, True), (1e-3, True), (0.0, False)])
def test_a_method_step_looks_the_sky_up_once_along_its_jittered_rays(synth_scene, monkeypatch, lr_pose, match):
    """A method step (appearance_crop 0.5: the match reads a window) looks the sky up once, along
    a jittered ray through every pixel of the view, and the image it trains is the render's
    Gaussians over the gained cubemap's lookup along those rays (to float rounding: the gain
    applied after the lookup). Under pose refinement the render's rays are the corrected
    camera's: two lookups, the match's along the pixel centres of the photo's camera. Without
    the sky colour match: the render's lookup alone."""
    import warpsky.model
    import warpsky.models

    cfg = preset("fast").replace(iterations=6, max_side=32, appearance_crop=0.5, lr_pose=lr_pose)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, sky_colour_match=match))
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    trainer.train_step()
    looked, composed, apps = [], [], []
    for module in (warpsky.models, warpsky.model):
        lookup = module.cubemap_lookup
        monkeypatch.setattr(module, "cubemap_lookup",
                            lambda d, c, lookup=lookup, **kw: looked.append(d.detach().clone()) or lookup(d, c, **kw))
    compose = warpsky.model.compose_sky
    monkeypatch.setattr(warpsky.model, "compose_sky",
                        lambda *a: composed.append([t.detach().clone() for t in a]) or compose(*a))
    read = trainer.model.view_appearance
    monkeypatch.setattr(trainer.model, "view_appearance",
                        lambda v, **kw: apps.append((v, read(v, **kw))) or apps[-1][1])
    trainer.train_step()
    (v, app), = apps
    h, w = v["height"], v["width"]
    (_, _, sky), = composed
    if not match:
        (rays,) = looked
        assert rays.shape == (h * w, 3) and app.sky_seen is None and app.sky_gain is None
    elif lr_pose == 0:
        (rays,) = looked
        assert rays.shape == (h * w, 3)
        centres = warpsky.models.pixel_ray_directions(v["viewmat"], v["K"], w, h, unit=False).reshape(-1, 3)
        unit = lambda d: torch.nn.functional.normalize(d, dim=-1)  # noqa: E731
        assert not torch.allclose(unit(rays), unit(centres))  # jittered
        gained = cubemap_lookup(rays, app.sky_cubemap[0].detach())  # warpsky.ops' own, not the one counted
        torch.testing.assert_close(sky, gained.reshape(h, w, 3), rtol=1e-5, atol=1e-6)
    else:
        match, render = looked
        centres = warpsky.models.pixel_ray_directions(v["viewmat"], v["K"], w, h, unit=False).reshape(-1, 3)
        torch.testing.assert_close(match, centres, rtol=0, atol=0)
        assert render.shape == (h * w, 3) and not torch.allclose(render, match)


def test_gaussian_initialisation():
    points = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    d = nearest_neighbour_distance(points, k=1)
    torch.testing.assert_close(d, torch.tensor([1.0, 1.0, 2.0, 3.0]))
    colors = torch.tensor([[0.5, 0.5, 0.5], [1.0, 0.0, 0.5], [0.2, 0.4, 0.6], [0.0, 0.0, 0.0]])
    p = init_gaussians(points, colors, sh_degree=2, opacity=0.1, features=torch.zeros(4, 7))
    assert p["shN"].shape == (4, 8, 3) and p["features"].shape == (4, 7)
    torch.testing.assert_close(0.28209479177387814 * p["sh0"][:, 0] + 0.5, colors)
    torch.testing.assert_close(torch.sigmoid(p["opacities"]), torch.full((4,), 0.1))
    assert scene_extent(torch.tensor([[0.0, 0, 0], [2.0, 0, 0]])) == pytest.approx(1.1)
    assert exponential_lr(1e-2, 1e-4, 50, 100) == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="no sparse points"):
        init_gaussians(torch.zeros(0, 3), torch.zeros(0, 3), 1, 0.1, None)


def test_bad_input_names_the_culprit(synth_scene, tmp_path):
    cfg = preset("fast").replace(iterations=1)
    with pytest.raises(SceneError, match="does-not-exist"):
        train(tmp_path / "does-not-exist", tmp_path / "run", cfg, progress=False)
    assert not (tmp_path / "run").exists()
    train(synth_scene, tmp_path / "run", cfg, progress=False)
    with pytest.raises(RunFolderError, match="already holds a run"):
        train(synth_scene, tmp_path / "run", cfg, progress=False)
    with pytest.raises(RunFolderError, match="not a warpsky run folder"):
        train(None, tmp_path / "empty", resume=True, progress=False)
    config = tmp_path / "run" / "config.json"
    config.write_text(config.read_text().replace(f'"version": {RUN_VERSION}', '"version": 99'))
    with pytest.raises(RunFolderError, match="another version"):
        train(None, tmp_path / "run", resume=True, progress=False)
    with pytest.raises(ValueError, match="TrainConfig.iterations"):
        TrainConfig(iterations=0)
    with pytest.raises(ValueError, match="unknown TrainConfig keys"):
        RunConfig.from_dict({"train": {"iters": 3}})
    assert RunConfig.from_dict(cfg.to_dict()) == cfg


def test_driver_measures_psnr_on_logged_steps_and_the_first_only(synth_scene, tmp_path, monkeypatch):
    """The driver asks the step for its PSNR (about 12 ops a photo) on the steps it logs only,
    and on its first step (for the progress bar);
    metrics.jsonl holds the same values as a trainer that measures it on every step, and the
    parameters after the run are the same bit for bit (the CPU's steps are deterministic)."""
    cfg = preset("fast").replace(iterations=7, max_side=32, log_every=3, eval_every=0, preview_every=0,
                                 checkpoint_every=0)
    asked, step = [], Trainer.train_step
    monkeypatch.setattr(Trainer, "train_step", lambda self, psnr=True: asked.append(psnr) or step(self, psnr))
    trainer, _ = train(synth_scene, tmp_path / "run", cfg, progress=False)
    monkeypatch.undo()
    assert asked == [True, False, True, False, False, True, True]
    reference = Trainer(open_scene(synth_scene, trainer.cfg), trainer.cfg)
    expected = [reference.train_step() for _ in range(cfg.train.iterations)]
    rows = [json.loads(r) for r in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [3, 6, 7]
    for r in rows:
        e = expected[r["step"] - 1]
        assert math.isfinite(r["psnr"]) and (r["psnr"], r["total"], r["l1"]) == (e["psnr"], e["total"], e["l1"])
    for k, p in trainer.model.params.items():
        assert torch.equal(p, reference.model.params[k]), k
    # nothing logged: the bar's PSNR comes from every 10th step (and the first and the last)
    asked.clear()
    monkeypatch.setattr(Trainer, "train_step", lambda self, psnr=True: asked.append(psnr) or step(self, psnr))
    train(synth_scene, tmp_path / "quiet", cfg.replace(iterations=12, log_every=0), progress=False)
    assert asked == [True] + [False] * 8 + [True, False, True]
