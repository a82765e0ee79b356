import numpy as np
import pytest
import torch
from PIL import Image

from shared_data import write_tiny_scene
from warpsky.data import scene as scene_mod
from warpsky.data.colmap import DistortedCameraError
from warpsky.data.scene import Scene, SceneError


def test_scene_views_shapes_and_values(tmp_path):
    poses = write_tiny_scene(tmp_path)
    s = Scene.load(tmp_path, downscale=2)
    assert len(s) == 2 and [v.name for v in s.views] == ["a.png", "b.png"]
    assert s.indices("train") == [0] and s.indices("test") == [1]
    v = s.views[1]
    assert (v.width, v.height) == (20, 15)
    assert v.viewmat.dtype == torch.float32 and v.viewmat.shape == (4, 4)
    np.testing.assert_allclose(v.viewmat[:3].numpy(), poses["b.png"], atol=1e-6)
    np.testing.assert_allclose(v.K.numpy(), [[25, 0, 10], [0, 26, 7.5], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(v.camera_center.numpy(), -poses["b.png"][:, :3].T @ poses["b.png"][:, 3], atol=1e-6)
    item = s[1]
    assert item["image"].shape == (15, 20, 3) and item["image"].dtype == torch.float32
    assert float(item["image"][..., 2].mean()) == pytest.approx(100 / 255, abs=1e-6)
    assert item["sky"].shape == (15, 20) and item["sky"].dtype == torch.bool
    assert bool(item["sky"][:7].all()) and not bool(item["sky"][8:].any())
    assert int(item["transient"].sum()) == 2 * 3  # the 4x6 corner, halved
    assert bool((item["sky"] ^ item["static"] ^ item["transient"]).all())  # one class per pixel
    assert s.points.shape == (3, 3) and s.colors.shape == (3, 3) and float(s.colors.max()) == 1.0


def test_photos_are_read_only_when_asked(tmp_path, monkeypatch):
    write_tiny_scene(tmp_path)
    calls = []
    real = scene_mod.load_image
    monkeypatch.setattr(scene_mod, "load_image", lambda *a: calls.append(a) or real(*a))
    s = Scene.load(tmp_path)
    assert calls == []
    s[0]
    assert len(calls) == 1


def test_split_options(tmp_path):
    write_tiny_scene(tmp_path)
    assert Scene.load(tmp_path, split=["a.png"]).indices("test") == [0]
    assert Scene.load(tmp_path, split=2).indices("test") == [0]
    (tmp_path / "split.tsv").unlink()
    assert Scene.load(tmp_path).indices("test") == [0]  # default: every 8th


def test_photos_that_do_not_match_the_poses(tmp_path):
    write_tiny_scene(tmp_path)
    Image.fromarray(np.zeros((31, 40, 3), np.uint8)).save(tmp_path / "images" / "b.png")
    with pytest.raises(SceneError, match=r"b.png is 40x31 but its camera 1 .* is 40x30"):
        Scene.load(tmp_path)
    (tmp_path / "images" / "b.png").unlink()
    with pytest.raises(SceneError, match=r"photo .*b.png of the COLMAP model .* is missing"):
        Scene.load(tmp_path)


def test_label_map_of_another_size_is_refused(tmp_path):
    from warpsky.segment.classes import save_label_map

    write_tiny_scene(tmp_path)
    save_label_map(tmp_path / "masks" / "a.png", np.ones((30, 30), np.uint8))
    s = Scene.load(tmp_path)
    with pytest.raises(SceneError, match=r"label map .*a.png is 30x30 but its photo is 40x30"):
        s[0]


def test_label_map_with_another_value_is_named(tmp_path):
    write_tiny_scene(tmp_path)
    labels = np.ones((30, 40), np.uint8)
    labels[:10, :10] = 7
    Image.fromarray(labels).save(tmp_path / "masks" / "b.png")  # a grey PNG written by another tool
    s = Scene.load(tmp_path)
    with pytest.raises(SceneError, match=r"label map .*masks/b.png: a pseudo-mask label map holds 0, 1, 2; found 7"):
        s[1]


def test_distorted_scene_needs_cache(tmp_path):
    from shared_data import write_tiny_model

    write_tiny_scene(tmp_path)
    write_tiny_model(tmp_path / "sparse" / "0", model="SIMPLE_RADIAL", params=(50.0, 20.0, 15.0, -0.2))
    with pytest.raises(DistortedCameraError, match="undistort"):
        Scene.load(tmp_path)
    with pytest.raises(SceneError, match="label maps of distorted photos"):
        Scene.load(tmp_path, undistort_cache=tmp_path / "cache")
    import shutil

    shutil.rmtree(tmp_path / "masks")
    s = Scene.load(tmp_path, undistort_cache=tmp_path / "cache")
    assert (tmp_path / "cache" / "sparse" / "0").is_dir()
    v = s.views[0]
    assert v.image_path.parent == tmp_path / "cache" / "images"
    assert s.image(0).shape == (v.height, v.width, 3)
    assert v.K[0, 0] == pytest.approx(50.0) and v.K[0, 1] == 0  # focal kept, pinhole


def test_nan_in_the_model_is_named(tmp_path):
    """A NaN sparse point or focal length is refused when the scene is read, naming the model
    (not later, in the nearest-neighbour search of the initial scales or in the rasteriser)."""
    import pycolmap

    write_tiny_scene(tmp_path)
    sparse = tmp_path / "sparse" / "0"
    rec = pycolmap.Reconstruction(sparse)
    rec.points3D[next(iter(rec.points3D))].xyz = np.array([np.nan, 0.0, 0.0])
    rec.write(sparse)
    with pytest.raises(SceneError, match=r"1 of the 3 sparse points in .*sparse/0 have NaN or infinite positions"):
        Scene.load(tmp_path)
    write_tiny_scene(tmp_path)
    rec = pycolmap.Reconstruction(sparse)
    rec.cameras[1].params = [np.nan, 52.0, 20.0, 15.0]
    rec.write(sparse)
    with pytest.raises(SceneError, match=r"photo a.png has a NaN or infinite pose or camera 1 in .*sparse/0"):
        Scene.load(tmp_path)
