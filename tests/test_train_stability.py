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


def test_a_held_non_finite_step_moves_nothing_and_is_judged_at_the_next(synth_scene, device):
    """A step that does not wait for its values (read_back False) and has a NaN gradient changes
    no parameter, no Adam moment or step count and no densification statistic (the device
    applies the skip); the guard records it when the next step settles it."""
    cfg = preset("fast")
    trainer = Trainer(open_scene(synth_scene, cfg), cfg, device)
    trainer.train_step()
    assert trainer.strategy.collects(trainer.step)
    params = {k: p.detach().clone() for k, p in trainer.model.params.items()}
    moments = {k: {n: v.clone() for n, v in o.state[o.param_groups[0]["params"][0]].items()}
               for k, o in trainer.optimizers.items()}
    stats = {k: trainer.strategy_state[k].clone() for k in ("grad2d", "count")}
    hook = trainer.model.params["opacities"].register_hook(lambda g: g * float("nan"))
    row = trainer.train_step(psnr=False, read_back=False)
    hook.remove()
    assert "skipped" not in row and "total" not in row and trainer.step == 2
    assert trainer.guard.events == [] and trainer.guard.holds
    for k, p in trainer.model.params.items():
        assert torch.equal(p.detach(), params[k]), k
    for k, o in trainer.optimizers.items():
        for n, v in o.state[o.param_groups[0]["params"][0]].items():
            assert torch.equal(v, moments[k][n]), (k, n)
    for k in stats:
        assert torch.equal(trainer.strategy_state[k], stats[k]), k
    row = trainer.train_step(psnr=False, read_back=False)  # a good step: it judges the held one
    assert trainer.guard.events == [{"step": 1, "event": "skip", "non_finite": "opacities"}]
    for k in ("means", "scales", "opacities"):  # a good step moves them again
        assert not torch.equal(trainer.model.params[k].detach(), params[k]), k
    assert trainer.settle_guard() is None and not trainer.guard.holds
    assert len(trainer.guard.events) == 1


def test_held_steps_roll_back_at_the_step_that_judges_them(synth_scene, device):
    """Repeated non-finite steps that were not waited for roll back at the step that judges the
    last of them: its row says rolled_back, the step count goes back to the snapshot's, and the
    guard's events are those of steps judged at once."""
    cfg = preset("fast")
    trainer = Trainer(open_scene(synth_scene, cfg), cfg, device)
    trainer.guard = StepGuard(max_bad_in_row=2, snapshot_every=2)
    assert trainer.train_step()["skipped"] == 0  # a good step: the snapshot (the state it started from)
    hook = trainer.model.params["opacities"].register_hook(lambda g: g * float("nan"))
    rows = [trainer.train_step(psnr=False, read_back=False) for _ in range(2)]
    hook.remove()
    assert [r.get("rolled_back", 0) for r in rows] == [0, 0] and trainer.step == 3
    row = trainer.train_step(psnr=False, read_back=False)
    assert row.get("rolled_back") == 1 and trainer.step == 0 and not trainer.guard.holds
    assert [(e["step"], e["event"]) for e in trainer.guard.events] == [(1, "skip"), (2, "rollback")]
    # held by the last step of a run: settle_guard judges it (here a rollback)
    trainer.model.params["opacities"].register_hook(lambda g: g * float("nan"))
    trainer.train_step(psnr=False, read_back=False)
    trainer.train_step(psnr=False, read_back=False)
    assert trainer.settle_guard()["rolled_back"] == 1 and trainer.step == 0
    with pytest.raises(ValueError, match="read_back=True"):
        trainer.train_step(psnr=True, read_back=False)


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
