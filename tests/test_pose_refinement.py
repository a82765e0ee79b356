"""Training-camera refinement (TrainConfig.lr_pose): a rendered camera's ``pose_delta`` finds a
known pose error back, and the trainer learns, checkpoints and restores one correction per
training photo."""

import pytest
import torch

from warpsky.camera_pose import corrected_viewmat
from warpsky.config import preset
from warpsky.eval import evaluate_views
from warpsky.model import Baked, open_run, pose_corrections
from warpsky.novel.cameras import cameras
from warpsky.run_folder import RunFolderError, open_scene
from warpsky.train.driver import train
from warpsky.train.loop import Trainer

from gaussian_scenes import random_scene


def _rotation_angle(r: torch.Tensor) -> float:
    """Angle [rad] of the rotation matrix ``r`` [3,3]."""
    return float(torch.arccos(((torch.trace(r) - 1) / 2).clamp(-1, 1)))


def test_pose_delta_recovers_a_known_pose_error():
    """The photo is rendered from the true camera; the camera given is off by 0.02 rad and 0.05
    units. Adam on ``pose_delta`` alone (the scene fixed) through Baked.render brings the
    corrected camera to within a tenth of the error in rotation and in the camera centre (about
    a twentieth here; float32's arccos near 1 floors the angle at about 1e-3)."""
    s = random_scene(n=120, width=48, height=40, seed=7, spread=0.9, scale_range=(0.05, 0.2))
    baked = Baked(means=s.means, quats=s.quats, scales=s.scales, opacities=s.opacities, sh=s.colors[:, None, :],
                  sh_degree=0, sky=None)
    camera = {"viewmat": s.viewmat, "K": s.K, "width": s.width, "height": s.height}
    target = baked.render(camera)["image"]
    error = torch.tensor([0.012, -0.01, 0.012, 0.03, -0.03, 0.02])
    wrong = corrected_viewmat(s.viewmat, error)
    delta = torch.zeros(6, requires_grad=True)
    opt = torch.optim.Adam([delta], lr=2e-3)
    for _ in range(300):
        opt.zero_grad()
        loss = (baked.render({**camera, "viewmat": wrong, "pose_delta": delta})["image"] - target).square().mean()
        loss.backward()
        opt.step()
    fixed = corrected_viewmat(wrong, delta.detach())

    def off(w):
        rot = _rotation_angle(w[:3, :3] @ s.viewmat[:3, :3].T)
        centre = lambda m: -m[:3, :3].T @ m[:3, 3]  # noqa: E731
        return rot, float((centre(w) - centre(s.viewmat)).norm())

    (rot0, move0), (rot1, move1) = off(wrong), off(fixed)
    assert rot0 > 0.015 and move0 > 0.04
    assert rot1 < 0.1 * rot0, (rot0, rot1)
    assert move1 < 0.1 * move0, (move0, move1)


def _config(lr_pose):
    return preset("fast").replace(iterations=6, max_side=32, lr_pose=lr_pose)


def test_trainer_learns_one_correction_per_drawn_photo_and_restores_it(synth_scene):
    cfg = _config(1e-3)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    drawn = set()
    for _ in range(6):
        drawn.update(trainer.draws.peek(1))
        trainer.train_step()
    rows = {trainer.train_ids.index(i) for i in drawn}
    moved = trainer.poses.delta.detach().abs().sum(dim=1) > 0
    assert set(torch.nonzero(moved).flatten().tolist()) == rows
    assert float(trainer.poses.delta.detach().abs().max()) < 0.05  # small steps at this rate
    state = trainer.state_dict()
    again = Trainer(open_scene(synth_scene, cfg), cfg)
    again.load_state_dict(state)
    assert torch.equal(again.poses.delta, trainer.poses.delta)
    assert again.pose_optimizer.state_dict()["state"][0]["step"] == trainer.pose_optimizer.state_dict()["state"][0]["step"]


def test_no_corrections_at_rate_zero(synth_scene):
    cfg = _config(0.0)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    trainer.train_step()
    assert trainer.poses is None and trainer.pose_optimizer is None
    assert trainer.state_dict()["poses"] is None


@pytest.fixture(scope="module")
def refined_run(synth_scene, tmp_path_factory):
    """(trainer, run folder) of a short run that refines its cameras."""
    folder = tmp_path_factory.mktemp("runs") / "refined"
    trainer, _ = train(synth_scene, folder, _config(1e-3), preset="fast", progress=False)
    return trainer, folder


def test_an_opened_run_renders_its_training_photos_with_their_corrections(refined_run):
    """``open_run`` gives each training photo the correction the trainer learnt (what ``warpsky
    eval --split train`` scores), the test photos none; their renders and scores match the
    trainer's own."""
    trainer, folder = refined_run
    run = open_run(folder)
    train_ids, test_ids = run.scene.indices("train"), run.scene.indices("test")
    assert sorted(run.pose_corrections) == train_ids
    moved = 0
    for i in train_ids:
        torch.testing.assert_close(run.view(i)["pose_delta"], trainer.posed_view(i)["pose_delta"].detach(),
                                   rtol=0, atol=0)
        moved += bool(run.view(i)["pose_delta"].abs().sum() > 0)
    assert moved >= 1
    assert all("pose_delta" not in run.view(i) for i in test_ids)
    i = next(i for i in train_ids if run.view(i)["pose_delta"].abs().sum() > 0)
    ours = evaluate_views(run.model, [run.view(i)], run.scene.root)[0]["psnr"]
    theirs = evaluate_views(trainer.model, [trainer.posed_view(i)], trainer.scene.root)[0]["psnr"]
    bare = evaluate_views(run.model, [{k: v for k, v in run.view(i).items() if k != "pose_delta"}],
                          run.scene.root)[0]["psnr"]
    assert abs(ours - theirs) < 1e-4 and ours != bare


def test_corrections_that_do_not_fit_the_scene_are_refused(synth_scene):
    scene = open_scene(synth_scene, _config(1e-3))
    n = len(scene.indices("train"))
    assert pose_corrections({"poses": None}, scene) == {}
    with pytest.raises(RunFolderError, match=rf"shape \({n + 1}, 6\).*{n} training photos"):
        pose_corrections({"poses": {"delta": torch.zeros(n + 1, 6)}}, scene)


def test_render_cameras_of_the_training_split_are_the_refined_ones(refined_run):
    """``--cameras train`` of a run that refined its cameras gives the corrected matrices, whose
    render equals the render of the photo's own camera with its ``pose_delta``; test cameras
    and cameras asked for without corrections keep the scene's matrices."""
    run = open_run(refined_run[1])
    train_ids = run.scene.indices("train")
    refined = cameras(run.scene, "train", corrections=run.pose_corrections)
    plain = cameras(run.scene, "train")
    app = run.model.view_appearance(run.view(train_ids[0]))
    baked = run.model.bake(app)
    checked = 0
    for cam, bare, i in zip(refined, plain, train_ids):
        delta = run.pose_corrections[i]
        torch.testing.assert_close(cam["viewmat"], corrected_viewmat(run.scene.views[i].viewmat, delta), rtol=0, atol=0)
        torch.testing.assert_close(bare["viewmat"], run.scene.views[i].viewmat, rtol=0, atol=0)
        if delta.abs().sum() > 0 and checked < 2:
            with torch.no_grad():
                direct = baked.render(cam)["image"]
                moved = baked.render({**bare, "pose_delta": delta})["image"]
            torch.testing.assert_close(direct, moved, rtol=0, atol=2e-5)
            assert (baked.render(bare)["image"] - direct).abs().max() > 1e-4  # the correction shows
            checked += 1
    assert checked == 2
    for cam, i in zip(cameras(run.scene, "test", corrections=run.pose_corrections), run.scene.indices("test")):
        torch.testing.assert_close(cam["viewmat"], run.scene.views[i].viewmat, rtol=0, atol=0)
