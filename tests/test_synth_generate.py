import argparse
import json

import numpy as np
import pytest
import torch
from PIL import Image

from warpsky.data.scene import Scene
from warpsky.segment.classes import TRANSIENT
from warpsky.synth.appearance import REFERENCE, Appearance, camera_response
from warpsky.synth.generate import SynthConfig, generate, look_at, pixel_rays, render_view
from warpsky.synth.raycast import cast
from warpsky.synth.world import static_shapes

CFG = SynthConfig(photos=12, size=64, seed=1, test_every=8, points=1500)


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Small tensors on a shared CPU: one thread avoids OpenMP waits (see generate's docstring)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = generate(tmp_path_factory.mktemp("synth") / "scene", CFG)
    return root, json.loads((root / "truth" / "appearance.json").read_text())


def png(path):
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64) / 255.0


def cam_of(meta, name):
    p = meta["photos"][name]
    return dict(name=name, viewmat=np.array(p["viewmat"]), K=np.array(p["K"]), width=64, height=48)


def test_layout_and_scene_load(synth):
    root, meta = synth
    for sub in ("images", "masks", "truth/clean", "truth/reference", "truth/sky", "truth/depth"):
        assert len(list((root / sub).iterdir())) == 12, sub
    s = Scene.load(root)
    assert len(s) == 12 and s.has_masks
    assert [s.views[i].name for i in s.indices("test")] == ["photo_000.png", "photo_008.png"]
    assert s.points.shape == (1500, 3) and 0 <= float(s.colors.min()) and float(s.colors.max()) <= 1
    for v in s.views:
        np.testing.assert_allclose(v.viewmat.numpy(), meta["photos"][v.name]["viewmat"], atol=1e-6)
        np.testing.assert_allclose(v.K.numpy(), meta["photos"][v.name]["K"], atol=1e-4)
        assert (v.width, v.height) == (64, 48)
    assert meta["reference_photo"] == "photo_001.png" and meta["photos"]["photo_001.png"]["split"] == "train"
    assert "truth/reference/photo_NNN.png" in (root / "truth" / "README.md").read_text()


def test_cameras_look_at_the_building(synth):
    _, meta = synth
    for name in meta["photos"]:
        cam = cam_of(meta, name)
        R = cam["viewmat"][:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        pc = cam["viewmat"] @ np.array([0, 0, 1.3, 1.0])
        u, v = (cam["K"] @ pc[:3])[:2] / pc[2]
        assert pc[2] > 4 and 0 < u < 64 and 0 < v < 48
    # look_at: target on the optical axis, world z up is image up (-y)
    V = look_at(np.array([0.0, -5, 1]), np.array([0.0, 0, 1]))
    np.testing.assert_allclose(V[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_sky_masks_match_an_independent_centre_ray_cast(synth):
    root, meta = synth
    for name in ["photo_002.png", "photo_009.png"]:
        o, d, _ = pixel_rays(cam_of(meta, name), 1)  # one ray through each pixel centre
        t, _, _ = cast(static_shapes(), o, d)
        centre_sky = ~torch.isfinite(t).reshape(48, 64).numpy()
        true_sky = np.asarray(Image.open(root / "truth" / "sky" / name)) > 127
        assert (centre_sky == true_sky).mean() > 0.97
        depth = np.load(root / "truth" / "depth" / name.replace(".png", ".npy"))
        np.testing.assert_array_equal(np.isinf(depth), true_sky)
        assert 0.05 < true_sky.mean() < 0.8


def test_transient_masks_mark_exactly_where_photo_differs_from_clean(synth):
    root, meta = synth
    fractions = []
    for name, p in meta["photos"].items():
        assert CFG.min_transients <= len(p["transients"]) <= CFG.max_transients
        lab = np.asarray(Image.open(root / "masks" / name))
        photo, clean = png(root / "images" / name), png(root / "truth" / "clean" / name)
        diff = np.abs(photo - clean).max(-1) > 1.5 / 255
        trans = lab == TRANSIENT
        near = np.zeros_like(trans)  # transient pixels and their 8 neighbours (partly covered pixels)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                near |= np.roll(np.roll(trans, dy, 0), dx, 1)
        assert not diff[~near].any()
        if trans.any():
            assert diff[trans].mean() > 0.9
        fractions.append(trans.mean())
        assert p["transient_fraction"] == pytest.approx(trans.mean())
    assert np.mean(fractions) > 0.03


def test_stored_appearance_re_renders_the_photo(synth):
    """The parameters in truth/appearance.json are the ones the photos were made with."""
    root, meta = synth
    for name in ["photo_000.png", "photo_005.png"]:
        p = meta["photos"][name]
        out = render_view(cam_of(meta, name), Appearance.from_dict(p["appearance"]), p["transients"], CFG.supersample)
        np.testing.assert_allclose(out["photo"].numpy(), png(root / "images" / name), atol=0.51 / 255 + 1e-6)
        np.testing.assert_allclose(out["reference"].numpy(), png(root / "truth" / "reference" / name), atol=0.51 / 255 + 1e-6)
        np.testing.assert_array_equal(out["labels"].numpy(), np.asarray(Image.open(root / "masks" / name)))


def test_camera_response_by_value():
    app = Appearance(exposure_ev=1.0, white_balance=(1.2, 1.0, 0.8), gamma=2.0)
    out = camera_response(app, torch.tensor([[0.2, 0.2, 0.2], [0.5, 0.5, 0.5]]))
    np.testing.assert_allclose(out.numpy(), [[0.48**0.5, 0.4**0.5, 0.32**0.5], [1.0, 1.0, 0.8**0.5]], rtol=1e-6)
    assert Appearance.from_dict(app.to_dict()) == app


def test_appearance_varies_and_reference_is_fixed(synth):
    root, meta = synth
    apps = {n: p["appearance"] for n, p in meta["photos"].items()}
    assert apps[meta["reference_photo"]] == meta["reference"]
    assert Appearance.from_dict(meta["reference"]) == REFERENCE
    np.testing.assert_array_equal(png(root / "truth" / "clean" / meta["reference_photo"]),
                                  png(root / "truth" / "reference" / meta["reference_photo"]))
    others = [a for n, a in apps.items() if n != meta["reference_photo"]]
    ev = np.array([a["exposure_ev"] for a in others])
    gamma = np.array([a["gamma"] for a in others])
    assert ev.min() >= -0.8 and ev.max() <= 0.8 and ev.std() > 0.2
    assert gamma.min() >= 1.6 and gamma.max() <= 2.8 and gamma.std() > 0.15
    assert all(a["white_balance"][1] == 1.0 for a in others)
    # appearance changes are large: clean photo vs its reference render, PSNR well below 20 dB
    psnr = []
    sky_means = []
    for n in meta["photos"]:
        clean, ref = png(root / "truth" / "clean" / n), png(root / "truth" / "reference" / n)
        sky = np.asarray(Image.open(root / "truth" / "sky" / n)) > 127
        sky_means.append(clean[sky].mean(0))
        if n != meta["reference_photo"]:
            psnr.append(-10 * np.log10(((clean - ref) ** 2).mean()))
    assert np.mean(psnr) < 20
    assert np.std(sky_means, axis=0).mean() > 0.03  # the sky changes per photo


def test_sparse_points_lie_on_visible_surfaces_with_reference_colours(synth):
    import pycolmap

    root, meta = synth
    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    assert rec.num_points3D() == 1500
    tracks = [p.track.length() for p in rec.points3D.values()]
    assert min(tracks) >= 1 and np.mean(tracks) > 2
    errs, eyes, pts, col_err, refs = [], [], [], [], {}
    for pid, p in list(rec.points3D.items())[:200]:
        for el in p.track.elements:  # every camera of a track sees the point (1 % depth test)
            im = rec.images[el.image_id]
            uv = im.points2D[el.point2D_idx].xy
            proj = rec.cameras[im.camera_id].img_from_cam(im.cam_from_world() * p.xyz)
            errs.append(np.linalg.norm(proj - uv))
            eyes.append(im.projection_center())
            pts.append(p.xyz)
            ref = refs.setdefault(im.name, png(root / "truth" / "reference" / im.name))
            col_err.append(np.abs(ref[int(uv[1]), int(uv[0])] - p.color / 255.0).mean())
    eyes, pts = np.array(eyes), np.array(pts)
    dist = np.linalg.norm(pts - eyes, axis=1)
    t, _, _ = cast(static_shapes(), torch.tensor(eyes, dtype=torch.float32), torch.tensor((pts - eyes) / dist[:, None], dtype=torch.float32))
    dist_err = np.abs(t.numpy() - dist) / dist
    assert max(errs) < 1e-3
    assert np.median(dist_err) < 1e-5 and np.quantile(dist_err, 0.98) < 0.01
    assert np.median(col_err) < 0.05


def test_same_seed_same_scene_and_bad_config(tmp_path):
    small = SynthConfig(photos=2, size=16, seed=3, points=50, test_every=0)
    a, b = generate(tmp_path / "a", small), generate(tmp_path / "b", small)
    np.testing.assert_array_equal(png(a / "images" / "photo_001.png"), png(b / "images" / "photo_001.png"))
    c = generate(tmp_path / "c", SynthConfig(photos=2, size=16, seed=4, points=50, test_every=0))
    assert np.abs(png(a / "images" / "photo_001.png") - png(c / "images" / "photo_001.png")).max() > 0.1
    with pytest.raises(FileExistsError, match="--force"):
        generate(tmp_path / "a", small)
    with pytest.raises(ValueError, match="photos must be >= 2"):
        SynthConfig(photos=1)
    with pytest.raises(ValueError, match="test_every must be 0"):
        SynthConfig(test_every=1)
    with pytest.raises(ValueError, match="min_transients"):
        SynthConfig(min_transients=4, max_transients=2)
    with pytest.raises(ValueError, match="points must be >= 1 .*got 0"):
        SynthConfig(points=0)


def test_generate_command(tmp_path, capsys):
    from warpsky.commands import synth as cmd

    parser = argparse.ArgumentParser()
    cmd.register(parser.add_subparsers())
    args = parser.parse_args(["synth", "-o", str(tmp_path / "g"), "--photos", "3", "--size", "16", "--points", "40",
                              "--test-every", "2", "--transients", "0", "1"])
    assert args.run(args) == 0
    assert "3 photos (2 test)" in capsys.readouterr().out
    meta = json.loads((tmp_path / "g" / "truth" / "appearance.json").read_text())
    assert meta["generator"]["size"] == 16 and meta["generator"]["max_transients"] == 1
    assert Image.open(tmp_path / "g" / "images" / "photo_000.png").size == (16, 12)
