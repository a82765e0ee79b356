"""Stability at the extremes of training: scaled scenes, near-black, blown-out and all-sky
photos, and a non-finite gradient, at small size. Training must neither produce NaN nor stall
silently."""

import dataclasses
import math
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from warpsky.config import preset
from warpsky.eval import evaluate_views
from warpsky.metrics import summarize
from warpsky.run_folder import open_scene
from warpsky.train.guard import StepGuard
from warpsky.train.loop import Trainer

STEPS = 60


def scaled(scene, s: float):
    """The same scene with the world scaled by ``s`` (points and camera centres)."""
    views = []
    for v in scene.views:
        vm = v.viewmat.clone()
        vm[:3, 3] *= s
        views.append(dataclasses.replace(v, viewmat=vm))
    scene.views, scene.points = views, scene.points * s
    return scene


def run(scene, cfg, steps=STEPS):
    trainer = Trainer(scene, cfg)
    rows = [trainer.train_step() for _ in range(steps)]
    for name, p in trainer.model.params.items():
        assert bool(torch.isfinite(p).all()), f"{name} is not finite"
    return trainer, rows


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scaled_scene_trains_like_the_original(synth_scene, scale):
    cfg = preset("fast")
    _, base = run(open_scene(synth_scene, cfg), cfg)
    trainer, rows = run(scaled(open_scene(synth_scene, cfg), scale), cfg)
    assert all(r["skipped"] == 0 for r in rows)
    psnr_base = np.mean([r["psnr"] for r in base[-20:]])
    psnr = np.mean([r["psnr"] for r in rows[-20:]])
    assert abs(psnr - psnr_base) < 1.0, (psnr, psnr_base)
    views = map(trainer.view, trainer.scene.indices("test"))
    assert np.isfinite(summarize(evaluate_views(trainer.model, views, trainer.scene.root))["psnr"])


def test_black_white_and_all_sky_photos(synth_scene, tmp_path):
    root = tmp_path / "scene"
    shutil.copytree(synth_scene, root)
    names = sorted(p.name for p in (root / "images").iterdir())
    for name, value in ((names[1], 0), (names[2], 255)):  # near-black and blown-out photos
        img = np.asarray(Image.open(root / "images" / name))
        Image.fromarray(np.full_like(img, value)).save(root / "images" / name)
    masks = Image.open(root / "masks" / names[3])  # a photo that is all sky
    sky = Image.fromarray(np.full_like(np.asarray(masks), 2), mode="P")
    sky.putpalette(masks.getpalette())
    sky.save(root / "masks" / names[3])
    cfg = preset("fast")
    trainer, rows = run(open_scene(root, cfg), cfg, steps=80)
    assert all(np.isfinite(r["total"]) for r in rows), [r["total"] for r in rows]
    assert trainer.guard.events == []


def test_non_finite_gradient_is_skipped_not_applied(synth_scene):
    cfg = preset("fast")
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    trainer.train_step()
    before = {k: p.detach().clone() for k, p in trainer.model.params.items()}
    hook = trainer.model.params["opacities"].register_hook(lambda g: g * float("nan"))
    row = trainer.train_step()
    hook.remove()
    assert row["skipped"] == 1 and trainer.step == 2
    for k, p in trainer.model.params.items():
        assert torch.equal(p.detach(), before[k]), k
    assert trainer.guard.events == [{"step": 1, "event": "skip", "non_finite": "opacities"}]
    assert trainer.train_step()["skipped"] == 0


def test_a_rollback_row_holds_a_nan_psnr_only_where_one_was_asked_for(synth_scene):
    """Repeated non-finite steps roll back to the last good snapshot; the row of that step says
    so, with a NaN PSNR when the step measured one and no PSNR key when it did not (the driver's
    progress bar then keeps the last measured value)."""
    cfg = preset("fast")
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    trainer.guard = StepGuard(max_bad_in_row=2, snapshot_every=2)
    assert trainer.train_step()["skipped"] == 0  # a good step: the snapshot

    def two_bad_steps(psnr: bool) -> list[dict]:
        # the rollback restores new parameter tensors: the hook goes with the old ones
        trainer.model.params["opacities"].register_hook(lambda g: g * float("nan"))
        return [trainer.train_step(psnr=psnr) for _ in range(2)]

    rows = two_bad_steps(False) + two_bad_steps(True)
    assert [r.get("rolled_back", 0) for r in rows] == [0, 1, 0, 1]
    assert "psnr" not in rows[1] and math.isnan(rows[3]["psnr"])
    assert [e["event"] for e in trainer.guard.events] == ["skip", "rollback", "skip", "rollback"]


def test_long_run_keeps_improving_and_stays_finite(synth_scene):
    """A long run at small size (32 px, 800 steps: eight densification rounds against the cap,
    three opacity resets) neither produces a non-finite value nor stalls: no guard event, the
    cap holds, and the training PSNR of the last 100 steps is well above that of the first."""
    cfg = preset("fast").replace(iterations=800, max_side=32, refine_start=50, refine_every=50, refine_stop=450,
                                 reset_every=200, cap_max=1500, grow_grad2d=0.0005)
    trainer, rows = run(open_scene(synth_scene, cfg), cfg, steps=800)
    assert trainer.guard.events == []
    assert all(np.isfinite(r["total"]) and r["skipped"] == 0 for r in rows)
    assert max(r["gaussians"] for r in rows) <= 1500
    first, last = np.mean([r["psnr"] for r in rows[:100]]), np.mean([r["psnr"] for r in rows[-100:]])
    assert last > first + 3.0, (first, last)
