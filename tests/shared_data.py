"""Helpers shared by the data/segment/synth tests: the shared-data path and tiny COLMAP scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

#: ../shared beside the repository (CI checks the repo out next to a shared/ folder).
SHARED = (Path(__file__).resolve().parents[1] / ".." / "shared").resolve()
STATUE = SHARED / "data" / "statue-of-liberty"
SACRE_COEUR = SHARED / "data" / "sacre-coeur" / "images"
DEEPLAB = SHARED / "models" / "deeplabv3_mnv2_ade20k_default_1.tflite"


def need(path: Path) -> Path:
    """Skip the test when a shared file or folder is absent."""
    if not path.exists():
        pytest.skip(f"{path} is absent (shared test data lives in ../shared beside the repo)")
    return path


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def write_tiny_model(folder: Path, size=(40, 30), model="PINHOLE", params=(50.0, 52.0, 20.0, 15.0), text=False):
    """A COLMAP model with 2 images (a.png, b.png) of one camera and 3 coloured points.

    Returns the 3x4 cam_from_world matrices written, by image name.
    """
    import pycolmap

    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, model, float(params[0]), size[0], size[1])
    cam.params = list(params)
    rec.add_camera_with_trivial_rig(cam)
    poses = {}
    for i, (name, ang, t) in enumerate([("a.png", 0.0, (0.1, -0.2, 3.0)), ("b.png", 0.3, (-0.5, 0.0, 2.5))], start=1):
        M = np.zeros((3, 4))
        M[:, :3], M[:, 3] = rot_x(ang), t
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i), pycolmap.Rigid3d(M))
        poses[name] = M
    for xyz, col in [((0, 0, 0), (255, 0, 0)), ((1, 0, 0.5), (0, 255, 0)), ((0, 1, -0.5), (0, 0, 51))]:
        rec.add_point3D(np.array(xyz, float), pycolmap.Track(), np.array(col, np.uint8))
    folder.mkdir(parents=True, exist_ok=True)
    if text:
        rec.write_text(folder)
    else:
        rec.write(folder)
    return poses


def write_tiny_scene(root: Path, size=(40, 30)):
    """A scene folder: model of :func:`write_tiny_model`, gradient photos, label maps, split."""
    from warpsky.data.split import write_nerfw_tsv
    from warpsky.segment.classes import save_label_map

    poses = write_tiny_model(root / "sparse" / "0", size)
    w, h = size
    for k, name in enumerate(poses):
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = np.arange(w)[None, :] * 6
        img[..., 1] = np.arange(h)[:, None] * 8
        img[..., 2] = 100 * k
        (root / "images").mkdir(parents=True, exist_ok=True)
        Image.fromarray(img).save(root / "images" / name)
        lab = np.ones((h, w), np.uint8)
        lab[: h // 2] = 2  # sky on top
        lab[-4:, :6] = 0  # a transient in the corner
        save_label_map(root / "masks" / name, lab)
    write_nerfw_tsv(root / "split.tsv", {"a.png": "train", "b.png": "test"})
    return poses
