"""Bad input to `warpsky render` / `export-*`: each gets an error naming the thing at fault; and the
photo rules (a photo outside the scene: its size, its label map)."""

import json
import shutil

import numpy as np
import OpenEXR
import pytest
import torch
from PIL import Image

from command_line import fails
from warpsky.model import open_run
from warpsky.novel.sources import photo_appearance
from warpsky.skyio import write_cubemap
from warpsky.skyio.exr import write_exr_rgb


@pytest.fixture(scope="module")
def opened(render_run):
    return open_run(render_run)


def render_sky(run, sky, out):
    return ["render", str(run), "-o", str(out), "--cubemap", str(sky), "--quiet"]


def good_cube(L=16):
    return np.full((6, 3, L, L), 0.5, np.float32)


def test_exr_of_the_wrong_size(render_run, tmp_path):
    write_exr_rgb(tmp_path / "sky.exr", np.full((30, 50, 3), 0.5, np.float32))
    fails(render_sky(render_run, tmp_path / "sky.exr", tmp_path / "o"), "sky.exr", "50x30", "neither a cross")


def test_exr_without_rgb_channels(render_run, tmp_path):
    path = tmp_path / "sky.exr"
    plane = np.full((48, 64), 0.5, np.float32)
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Y": plane, "A": plane}) as f:
        f.write(str(path))
    fails(render_sky(render_run, path, tmp_path / "o"), "sky.exr", "missing EXR channel(s) R, G, B")


def test_non_square_faces(render_run, tmp_path):
    write_cubemap(tmp_path / "sky.exr", good_cube(), layout="faces")
    write_exr_rgb(tmp_path / "sky_py.exr", np.full((12, 16, 3), 0.5, np.float32))
    fails(render_sky(render_run, tmp_path / "sky.exr", tmp_path / "o"), "sky_py.exr", "must be square", "16x12")


def test_cross_whose_faces_are_not_square(render_run, tmp_path):
    write_exr_rgb(tmp_path / "sky.exr", np.full((40, 64, 3), 0.5, np.float32))  # 16 x 13.3 px cells
    fails(render_sky(render_run, tmp_path / "sky.exr", tmp_path / "o") + ["--layout", "cross"], "sky.exr",
          "square faces", "64x40")


@pytest.mark.parametrize("value, fault", [(np.nan, "NaN or infinite"), (-0.25, "negative (min -0.25)")])
def test_nan_or_negative_texels(render_run, tmp_path, value, fault):
    image = np.full((16, 96, 3), 0.5, np.float32)  # a strip
    image[3, 40, 1] = value
    write_exr_rgb(tmp_path / "sky.exr", image)
    fails(render_sky(render_run, tmp_path / "sky.exr", tmp_path / "o"), "sky.exr", "1 texel values are " + fault)


def test_a_scene_photo_by_its_file_name_alone(render_run, opened, tmp_path, monkeypatch):
    """--appearance NAME, with no file NAME here, is the scene's photo of that name: the same
    appearance as its path; a name that is neither a file nor a scene photo is refused by name."""
    monkeypatch.chdir(tmp_path)
    v = opened.scene.views[opened.scene.indices("test")[0]]
    by_name, by_path = photo_appearance(opened, v.image_path.name), photo_appearance(opened, v.image_path)
    assert by_path.colour_gain is not None  # a scene photo's: the colour match applied
    for field in ("l_s", "l_b", "l_sf", "sky_cubemap", "colour_gain", "colour_offset"):
        assert torch.equal(getattr(by_name, field), getattr(by_path, field)), field
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), "--appearance", "nosuch.png"],
          "photo nosuch.png does not exist", "no photo of the scene", "has that name")


def outside_copy(opened, tmp_path, size=None):
    """A scene photo copied outside the scene under another name (resized to ``size``), its label map."""
    v = opened.scene.views[0]
    photo, labels = tmp_path / "new.png", tmp_path / "new_labels.png"
    with Image.open(v.image_path) as im:
        (im.resize(size, Image.Resampling.BOX) if size else im).save(photo)
    shutil.copy(v.mask_path, labels)
    return photo, labels


def test_photo_outside_the_scene_needs_a_label_map(render_run, opened, tmp_path):
    photo, _ = outside_copy(opened, tmp_path)
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), "--appearance", str(photo)],
          "new.png", "not a photo of the scene", "records no segmentation backend", "--mask", "--backend")


def test_photo_outside_the_scene_with_its_label_map_gets_the_scene_photos_appearance(opened, tmp_path):
    photo, labels = outside_copy(opened, tmp_path)
    inside = photo_appearance(opened, opened.scene.views[0].image_path)
    outside = photo_appearance(opened, photo, mask=labels)
    torch.testing.assert_close(outside.l_s, inside.l_s, rtol=0, atol=0)
    torch.testing.assert_close(outside.l_b, inside.l_b, rtol=0, atol=0)


def test_photo_of_another_size_is_refused_unless_resized(render_run, opened, tmp_path):
    w, h = Image.open(opened.scene.views[0].image_path).size
    photo, _ = outside_copy(opened, tmp_path, (w // 2, w // 2))
    square = tmp_path / "square_labels.png"
    Image.new("P", (w // 2, w // 2), 1).save(square)
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), "--appearance", str(photo), "--mask", str(square)],
          "new.png", f"{w // 2}x{w // 2}", f"the scene's photos are {w}x{h}", "--resize")
    app = photo_appearance(opened, photo, mask=square, resize=True)
    assert app.l_s.shape == (1, opened.cfg.model.embedding_dim)


def test_label_map_of_another_size_than_its_photo(render_run, opened, tmp_path):
    photo, _ = outside_copy(opened, tmp_path)
    small = tmp_path / "small_labels.png"
    Image.new("P", (8, 6), 1).save(small)
    fails(["export-ply", str(render_run), "--appearance", str(photo), "--mask", str(small), "-o", str(tmp_path / "x.ply")],
          "small_labels.png", "is 8x6", "new.png")


def copied_run(render_run, tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(render_run / "config.json", run / "config.json")
    shutil.copy(render_run / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")
    return run


def test_run_folder_of_another_version(render_run, opened, tmp_path):
    run = copied_run(render_run, tmp_path)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "version": 999}))
    photo = str(opened.scene.views[0].image_path)
    fails(["export-sky", str(run), "--appearance", photo, "-o", str(tmp_path / "s.exr")],
          "config.json", "run format 999", "another version")


def test_checkpoint_of_another_version(render_run, opened, tmp_path):
    run = copied_run(render_run, tmp_path)
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    torch.save({**state, "version": 0}, run / "checkpoints" / "last.pt")
    fails(["render", str(run), "-o", str(tmp_path / "o"), "--appearance", str(opened.scene.views[0].image_path)],
          "last.pt", "run format 0", "another version")


def test_not_a_run_folder(tmp_path):
    fails(["render", str(tmp_path), "-o", str(tmp_path / "o"), "--cubemap", "x.exr"], "config.json is missing")


@pytest.mark.parametrize("cams, fault", [
    ([{"viewmat": np.eye(4).tolist(), "K": np.eye(3).tolist(), "width": 8}], "entry 0: needs keys"),
    ([{"viewmat": np.eye(3).tolist(), "K": np.eye(3).tolist(), "width": 8, "height": 6}], "viewmat must be 4x4"),
    ([{"viewmat": np.eye(4).tolist(), "K": np.eye(3).tolist(), "width": 0, "height": 6}], "positive integers"),
    ([{"viewmat": np.diag([2.0, 1, 1, 1]).tolist(), "K": np.eye(3).tolist(), "width": 8, "height": 6}],
     "viewmat's 3x3 block is not a rotation (|R^T R - I| up to 3"),
    ([{"viewmat": np.diag([-1.0, 1, 1, 1]).tolist(), "K": np.eye(3).tolist(), "width": 8, "height": 6}],
     "not a rotation (|R^T R - I| up to 0, det -1)"),
    ([{"viewmat": (np.eye(4) + np.eye(4, k=-3)).tolist(), "K": np.eye(3).tolist(), "width": 8, "height": 6}],
     "viewmat's last row must be 0 0 0 1, got [1.0, 0.0, 0.0, 1.0]"),
    ([{"viewmat": np.eye(4).tolist(), "K": [[50, 0.5, 4], [0, 50, 3], [0, 0, 1]], "width": 8, "height": 6}],
     "K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"),
    ([{"viewmat": np.eye(4).tolist(), "K": [[-50, 0, 4], [0, 50, 3], [0, 0, 1]], "width": 8, "height": 6}],
     "with fx, fy > 0"),
])
def test_bad_camera_file(render_run, opened, tmp_path, cams, fault):
    path = tmp_path / "cams.json"
    path.write_text(json.dumps(cams))
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), "--appearance", str(opened.scene.views[0].image_path),
           "--cameras", str(path)], "cams.json", fault)


def test_interpolation_steps_and_cameras_must_match(render_run, opened, tmp_path):
    a, b = (str(opened.scene.views[i].image_path) for i in (0, 1))
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), "--embedding-from", a, "--to", b, "--steps", "5",
           "--cameras", "train"], "cameras and 5 appearances", "--view")



@pytest.mark.parametrize("extra,fault", [
    (["--appearance", "A", "--to", "B"], "--to IMG_B goes with --embedding-from IMG_A"),
    (["--appearance", "A", "--frames", "5"], "--frames sets the frames of --cameras orbit, not of --cameras test"),
    (["--appearance", "A", "--cameras", "orbit", "--frames", "0"], "--frames must be >= 1, got 0"),
    (["--appearance", "A", "--cameras", "orbit", "--fps", "0"], "--fps must be a positive frame rate, got 0.0"),
    (["--appearance", "A", "--cameras", "orbit", "--fps", "-3"], "--fps must be a positive frame rate, got -3.0"),
    (["--appearance", "A", "--cameras", "orbit", "--fps", "nan"], "--fps must be a positive frame rate, got nan"),
])
def test_options_that_cannot_apply_are_refused_before_anything_is_written(render_run, opened, tmp_path, extra, fault):
    a, b = (str(opened.scene.views[i].image_path) for i in (0, 1))
    fails(["render", str(render_run), "-o", str(tmp_path / "o"), *[{"A": a, "B": b}.get(x, x) for x in extra]], fault)
    assert not (tmp_path / "o").exists()

def test_scene_backend_comes_from_prepare_json(tmp_path):
    from shared_data import DEEPLAB, need

    from warpsky.novel.sources import scene_backend

    assert scene_backend(tmp_path) is None  # no prepare.json (a generated scene)
    spec = {"backend": "masks", "model": str(tmp_path), "classes": "default"}
    (tmp_path / "prepare.json").write_text(json.dumps({"segmentation": spec}))
    assert scene_backend(tmp_path) is None  # the masks backend knows only the scene's photos
    spec = {"backend": "deeplab-ade20k", "model": str(tmp_path / "absent.tflite"), "classes": "default"}
    (tmp_path / "prepare.json").write_text(json.dumps({"segmentation": spec}))
    with pytest.raises(ValueError, match=r"prepare.json records the deeplab-ade20k backend.*absent.tflite.*--mask"):
        scene_backend(tmp_path)
    spec["model"] = str(need(DEEPLAB))
    (tmp_path / "prepare.json").write_text(json.dumps({"segmentation": spec}))
    assert scene_backend(tmp_path).model_path == DEEPLAB


def test_photo_outside_the_scene_is_segmented_by_the_given_backend(opened, tmp_path):
    from shared_data import DEEPLAB, need

    from warpsky.segment.backends import make_backend
    from warpsky.segment.classes import save_label_map

    backend = make_backend("deeplab-ade20k", model=need(DEEPLAB))
    photo, _ = outside_copy(opened, tmp_path)
    save_label_map(tmp_path / "segmented.png", backend(np.asarray(Image.open(photo).convert("RGB")), photo.name))
    by_backend = photo_appearance(opened, photo, backend=backend)
    by_mask = photo_appearance(opened, photo, mask=tmp_path / "segmented.png")
    torch.testing.assert_close(by_backend.l_s, by_mask.l_s, rtol=0, atol=0)
    torch.testing.assert_close(by_backend.l_b, by_mask.l_b, rtol=0, atol=0)


def test_export_sky_to_another_suffix_is_refused_before_the_run_is_opened(tmp_path):
    fails(["export-sky", str(tmp_path / "no-run"), "--appearance", "x.png", "-o", str(tmp_path / "sky.png")],
          f"-o {tmp_path / 'sky.png'}: cubemap data is written as .exr; name a .exr file")
