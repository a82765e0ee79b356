import argparse
import hashlib
import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

from shared_data import DEEPLAB, SACRE_COEUR, STATUE, need
from warpsky.data.colmap import read_model
from warpsky.data.prepare import prepare_scene
from warpsky.data.scene import Scene
from warpsky.data.sfm import SfMError
from warpsky.data.split import SplitError, read_nerfw_tsv
from warpsky.segment.backends import make_backend
from warpsky.segment.classes import SKY, TRANSIENT
from warpsky.synth.generate import SynthConfig, generate


def tree_digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        h.update(str(p.relative_to(folder)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def tiny_synth(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("in") / "synth", SynthConfig(photos=6, size=32, points=100, test_every=3))


def test_posed_pinhole_input_keeps_poses_and_masks_backend(tiny_synth, tmp_path):
    before = tree_digest(tiny_synth)
    backend = make_backend("masks", model=tiny_synth / "masks")
    summary = prepare_scene(tiny_synth, tmp_path / "scene", backend, split=tiny_synth / "split.tsv")
    assert tree_digest(tiny_synth) == before  # input untouched
    out = tmp_path / "scene"
    assert summary["registered"] == 6 and summary["photos"] == 6 and summary["undistorted"] is False
    assert sorted(p.name for p in out.iterdir()) == ["contact_sheet.png", "images", "masks", "prepare.json", "sparse", "split.tsv"]
    assert all((out / "images" / f"photo_{i:03d}.png").is_symlink() for i in range(6))
    for i in range(6):
        n = f"photo_{i:03d}.png"
        np.testing.assert_array_equal(np.asarray(Image.open(out / "masks" / n)), np.asarray(Image.open(tiny_synth / "masks" / n)))
    assert read_nerfw_tsv(out / "split.tsv") == read_nerfw_tsv(tiny_synth / "split.tsv")
    a, b = Scene.load(tiny_synth), Scene.load(out)
    for va, vb in zip(a.views, b.views):
        np.testing.assert_array_equal(va.viewmat.numpy(), vb.viewmat.numpy())
    share = summary["pixel_share"]
    assert sum(share.values()) == pytest.approx(1.0)
    truth = np.mean([(np.asarray(Image.open(tiny_synth / "masks" / f"photo_{i:03d}.png")) == SKY).mean() for i in range(6)])
    assert share["sky"] == pytest.approx(truth)
    assert "track_check" not in summary  # off unless asked for


def test_track_check_reads_each_photos_tracked_keypoints(tiny_synth, tmp_path):
    """Asked for, the check runs (on masks of a folder too) with the keypoints of the scene's model."""
    from warpsky.data.colmap import tracked_keypoints

    summary = prepare_scene(tiny_synth, tmp_path / "scene", make_backend("masks", model=tiny_synth / "masks"),
                            split=tiny_synth / "split.tsv", track_check=True)
    tc = summary["track_check"]
    assert sorted(tc["per_photo"]) == [f"photo_{i:03d}.png" for i in range(6)]
    rec = read_model(tmp_path / "scene" / "sparse" / "0")
    counts = [len(tracked_keypoints(im)) for im in rec.images.values()]
    assert min(counts) > 0 and all(len(p) == 2 for im in rec.images.values() for p in tracked_keypoints(im))
    # the generated masks' transients are objects that move between photos: none is tracked
    assert tc["regions"] == 0 and tc["pixel_share"] == 0


def test_bad_requests_are_refused(tiny_synth, tmp_path):
    backend = make_backend("masks", model=tiny_synth / "masks")
    with pytest.raises(ValueError, match="must lie outside the input folder"):
        prepare_scene(tiny_synth, tiny_synth / "out", backend)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep")
    with pytest.raises(FileExistsError, match="--force"):
        prepare_scene(tiny_synth, tmp_path / "full", backend)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SfMError, match="holds no photos"):
        prepare_scene(tmp_path / "empty", tmp_path / "o", backend)
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_test_list_is_checked_before_posing_and_unregistered_names_reported(tiny_synth, tmp_path):
    backend = make_backend("masks", model=tiny_synth / "masks")
    with pytest.raises(SplitError, match=r"names 1 photos that are not in .*images: \['zz.png'\]"):
        prepare_scene(tiny_synth, tmp_path / "o", backend, split=["photo_001.png", "zz.png"])
    assert not (tmp_path / "o").exists()
    bad_tsv = tmp_path / "bad.tsv"
    bad_tsv.write_text("name\tid\tsplit\n")
    with pytest.raises(SplitError, match="bad.tsv: the header"):
        prepare_scene(tiny_synth, tmp_path / "o", backend, split=bad_tsv)
    # a photo in the folder that the COLMAP model does not pose: listed as test, left out, named
    shutil.copytree(tiny_synth, tmp_path / "in")
    shutil.copy(tmp_path / "in" / "images" / "photo_000.png", tmp_path / "in" / "images" / "extra.png")
    summary = prepare_scene(tmp_path / "in", tmp_path / "scene", backend, split=["photo_001.png", "extra.png"])
    assert summary["unregistered_test"] == ["extra.png"] and summary["test"] == 1
    assert [n for n, v in read_nerfw_tsv(tmp_path / "scene" / "split.tsv").items() if v == "test"] == ["photo_001.png"]


def test_distorted_statue_is_undistorted_and_segmented(tmp_path):
    """A 4-photo subset of the statue (SIMPLE_RADIAL) through the CLI with the TFLite model."""
    import pycolmap

    need(STATUE)
    need(DEEPLAB)
    rec = pycolmap.Reconstruction(str(STATUE / "sparse" / "0"))
    for f in sorted(rec.reg_frame_ids())[4:]:
        rec.deregister_frame(f)
    (tmp_path / "in" / "sparse" / "0").mkdir(parents=True)
    rec.write(tmp_path / "in" / "sparse" / "0")
    os.symlink(STATUE / "images", tmp_path / "in" / "images")

    from warpsky.commands import prepare as cmd

    parser = argparse.ArgumentParser()
    cmd.register(parser.add_subparsers())
    args = parser.parse_args(["prepare", str(tmp_path / "in"), "-o", str(tmp_path / "scene"), "--model", str(DEEPLAB),
                              "--test-every", "2", "--track-check"])
    assert args.run(args) == 0
    out = tmp_path / "scene"
    model = read_model(out / "sparse" / "0")
    cam = next(iter(model.cameras.values()))
    assert (cam.model.name, cam.width, cam.height) == ("PINHOLE", 813, 1252)
    s = Scene.load(out, max_side=300)
    assert len(s) == 4 and s.has_masks and s.indices("test") == [0, 2]
    shares = []
    for i in range(4):
        lab = s.label_map(i)
        assert lab.shape == (300, 195) and set(np.unique(lab)) <= {0, 1, 2}
        shares.append((lab == SKY).mean())
    assert 0.5 < np.mean(shares) < 0.95  # the statue stands in the sky
    with Image.open(out / "contact_sheet.png") as im:
        assert im.width > 300 and im.height >= 160
    # DeepLab calls the statue a "person"; its regions hold SfM points, so most become static
    summary = json.loads((out / "prepare.json").read_text())
    tc = summary["track_check"]
    assert tc["regions"] > 0 and not tc["unchecked"]
    assert tc["pixel_share"] > 0.01  # of all pixels; the segmenter calls about 4 % of them transient


def test_unposed_sacre_coeur_photos_are_registered(tmp_path):
    """SfM with pycolmap on 10 tourist photos (features at 800 px), then DeepLab masks."""
    need(SACRE_COEUR)
    need(DEEPLAB)
    summary = prepare_scene(SACRE_COEUR, tmp_path / "sc", make_backend("deeplab-ade20k", model=DEEPLAB),
                            sfm_options={"max_image_size": 800}, track_check=True)
    assert summary["posed_by"] == "pycolmap" and summary["photos"] == 10 and summary["registered"] == 10
    s = Scene.load(tmp_path / "sc", max_side=64)
    assert len(s) == 10 and s.points.shape[0] > 500
    assert all(v.K[0, 1] == 0 and v.K[0, 0] > 0 for v in s.views)
    share = summary["pixel_share"]
    assert share["sky"] > 0.03 and share["transient"] > 0.01  # sky above, crowds on the stairs
    # camera centres spread out (a real reconstruction, not all at one place)
    centres = np.stack([v.camera_center.numpy() for v in s.views])
    assert np.linalg.norm(centres - centres.mean(0), axis=1).max() > 1e-2
    assert any((s.label_map(i) == TRANSIENT).mean() > 0.02 for i in range(10))
    assert summary["track_check"]["regions"] == 0  # the crowds hold no tracked keypoint: they stay transient


def test_vocab_tree_matching_needs_a_local_tree(tmp_path, monkeypatch):
    """Offline, pycolmap's own download of the default tree aborts the process: warpsky checks first."""
    from warpsky.data.sfm import find_vocab_tree, run_sfm

    monkeypatch.setenv("WARPSKY_MODEL_DIR", str(tmp_path / "models"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    (tmp_path / "photos").mkdir()
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "photos" / "a.jpg")
    with pytest.raises(SfMError, match=r"download https://.*vocab_tree_faiss_flickr100K_words256K.bin into .*cache/warpsky/models"):
        run_sfm(tmp_path / "photos", tmp_path / "work", matcher="vocabtree")
    assert not (tmp_path / "work" / "database.db").exists()  # refused before any work
    with pytest.raises(SfMError, match="nope.bin does not exist"):
        find_vocab_tree(tmp_path / "nope.bin")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "vocab_tree_faiss_flickr100K_words256K.bin").write_bytes(b"")
    assert find_vocab_tree() == tmp_path / "models" / "vocab_tree_faiss_flickr100K_words256K.bin"


def test_ctrl_c_during_sfm_keeps_the_scene_that_was_there(tiny_synth, tmp_path, monkeypatch):
    """--force over a scene, then Ctrl-C while the photos are posed: the old scene stays whole and
    no temporary folder is left beside it."""
    from warpsky.data import sfm

    out = tmp_path / "scene"
    prepare_scene(tiny_synth, out, make_backend("masks", model=tiny_synth / "masks"), split=tiny_synth / "split.tsv")
    before = tree_digest(out)
    photos = tmp_path / "photos"
    shutil.copytree(tiny_synth / "images", photos)  # no model: prepare must run SfM

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sfm, "run_sfm", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prepare_scene(photos, out, make_backend("masks", model=tiny_synth / "masks"), overwrite=True)
    assert tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos", "scene"]
