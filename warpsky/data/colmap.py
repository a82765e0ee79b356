"""COLMAP models through pycolmap: cameras, world-to-camera poses, sparse points, undistortion.

Conventions: ``viewmat`` is world-to-camera, 4x4, OpenCV axes (x right, y down, z forward), which
is COLMAP's own ``cam_from_world``. ``K`` is the 3x3 pinhole matrix in pixels with pixel centres
at +0.5 (COLMAP's convention too, so no shift is needed).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np

from ..signals import signal_handler

#: camera models that are already pinhole (no distortion to remove).
PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
#: distorted camera models this loader accepts; they are undistorted once into a cache.
DISTORTED_MODELS = ("SIMPLE_RADIAL", "RADIAL", "OPENCV")

_MODEL_FILES = ("cameras", "images", "points3D")


def import_pycolmap():
    """The pycolmap module, for every warpsky module that uses it.

    Its first import installs glog's failure signal handler, which answers a SIGTERM (``kill``,
    ``timeout``, a batch scheduler's stop) with a C stack trace on stderr as if the process had
    crashed. SIGTERM gets back the handler it had before the import (by default: end quietly);
    the handler stays for the signals of real crashes (SIGSEGV, SIGABRT, ...), where its trace helps."""
    before = signal.getsignal(signal.SIGTERM)  # None: a handler that Python did not set
    first = "pycolmap" not in sys.modules and before is not None
    with signal_handler(before, signal.SIGTERM) if first else contextlib.nullcontext():
        import pycolmap
    return pycolmap


class ColmapModelError(ValueError):
    """A COLMAP model is missing, malformed or uses a camera model warpsky cannot use."""


class DistortedCameraError(ColmapModelError):
    """A camera has lens distortion; the message says how to undistort."""


def find_model_format(sparse_dir: str | os.PathLike) -> str:
    """Return ``"bin"`` or ``"txt"`` for a COLMAP model folder, or raise naming what is missing."""
    sparse_dir = Path(sparse_dir)
    if not sparse_dir.is_dir():
        raise ColmapModelError(f"COLMAP model folder {sparse_dir} does not exist")
    for ext in ("bin", "txt"):
        if all((sparse_dir / f"{name}.{ext}").is_file() for name in _MODEL_FILES):
            return ext
    present = sorted(p.name for p in sparse_dir.iterdir())
    raise ColmapModelError(
        f"{sparse_dir} is not a COLMAP model: it needs cameras, images and points3D as .bin or "
        f".txt, it holds {present}"
    )


def read_model(sparse_dir: str | os.PathLike):
    """Read a COLMAP model (binary or text) into a ``pycolmap.Reconstruction``."""
    pycolmap = import_pycolmap()

    sparse_dir = Path(sparse_dir)
    ext = find_model_format(sparse_dir)
    rec = pycolmap.Reconstruction()
    try:
        if ext == "bin":
            rec.read_binary(sparse_dir)
        else:
            rec.read_text(sparse_dir)
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError on bad bytes
        raise ColmapModelError(f"cannot read the COLMAP model in {sparse_dir} ({ext}): {exc}") from exc
    if rec.num_reg_images() == 0:
        raise ColmapModelError(f"the COLMAP model in {sparse_dir} has no registered images")
    for cam in rec.cameras.values():
        if cam.model.name not in PINHOLE_MODELS + DISTORTED_MODELS:
            raise ColmapModelError(
                f"camera {cam.camera_id} in {sparse_dir} is {cam.model.name}; warpsky reads "
                f"{', '.join(PINHOLE_MODELS + DISTORTED_MODELS)}"
            )
    return rec


def is_distorted_camera(camera) -> bool:
    """True when a pycolmap camera has a distortion parameter that is not zero."""
    try:
        pinhole_K(camera)
    except DistortedCameraError:
        return True
    return False


def is_distorted(rec) -> bool:
    """True when any camera of the model is distorted."""
    return any(is_distorted_camera(cam) for cam in rec.cameras.values())


def pinhole_K(camera) -> np.ndarray:
    """The 3x3 intrinsics (float64, pixels) of a pinhole-equivalent pycolmap camera.

    Distorted models with all distortion parameters at zero are accepted; others raise
    :class:`DistortedCameraError`.
    """
    name = camera.model.name
    params = np.asarray(camera.params, dtype=np.float64)
    if name == "SIMPLE_PINHOLE" or (name in ("SIMPLE_RADIAL", "RADIAL") and np.all(params[3:] == 0)):
        fx = fy = params[0]
        cx, cy = params[1], params[2]
    elif name == "PINHOLE" or (name == "OPENCV" and np.all(params[4:] == 0)):
        fx, fy, cx, cy = params[:4]
    else:
        raise DistortedCameraError(
            f"camera {camera.camera_id} is {name} with distortion {params.tolist()}: undistort it "
            f"first, e.g. `warpsky prepare IN_DIR -o SCENE_DIR` (writes a PINHOLE scene), or load "
            f"with Scene.load(..., undistort_cache=DIR)"
        )
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def viewmat(image) -> np.ndarray:
    """World-to-camera 4x4 matrix (float64, OpenCV axes) of a registered pycolmap image."""
    mat = np.eye(4)
    mat[:3, :4] = image.cam_from_world().matrix()
    return mat


def sparse_points(rec) -> tuple[np.ndarray, np.ndarray]:
    """Sparse points of a model: positions [M,3] float32 (world units) and colours [M,3] in [0,1]."""
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], dtype=np.float32).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.float32).reshape(-1, 3) / 255.0
    return xyz, rgb


def tracked_keypoints(image) -> np.ndarray:
    """Keypoints [K,2] float64 (x, y) [px] of a registered pycolmap image that belong to a
    triangulated 3D point, i.e. were matched in other photos consistently with the poses (COLMAP's
    convention: the top-left pixel's centre at (0.5, 0.5))."""
    xy = [p.xy for p in image.points2D if p.has_point3D()]
    return np.array(xy, dtype=np.float64).reshape(-1, 2)


def _model_key(sparse_dir: Path, image_dir: Path) -> str:
    """A key that changes when the model files or the image folder's path change."""
    h = hashlib.sha256(str(image_dir.resolve()).encode())
    for name in sorted(os.listdir(sparse_dir)):
        st = (sparse_dir / name).stat()
        h.update(f"{name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:16]


def undistort(sparse_dir: str | os.PathLike, image_dir: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """Undistort a model and its photos once into ``out_dir`` (``images/``, ``sparse/0/``).

    Uses pycolmap's undistortion (PINHOLE output). A ``.key`` file records which model produced
    the cache; a second call with the same model returns at once. Returns ``out_dir``.
    """
    pycolmap = import_pycolmap()

    sparse_dir, image_dir, out_dir = Path(sparse_dir), Path(image_dir), Path(out_dir)
    rec = read_model(sparse_dir)
    key = _model_key(sparse_dir, image_dir)
    stamp = out_dir / ".key"
    if stamp.is_file() and stamp.read_text() == key:
        return out_dir
    missing = [img.name for img in rec.images.values() if not (image_dir / img.name).is_file()]
    if missing:
        raise ColmapModelError(f"{len(missing)} photos of the model in {sparse_dir} are not in {image_dir}: {missing[:5]}")
    from ..atomic import atomic_dir

    with atomic_dir(out_dir) as tmp:
        pycolmap.undistort_images(str(tmp), str(sparse_dir), str(image_dir), output_type="COLMAP")
        (tmp / "sparse" / "0").mkdir()
        for name in os.listdir(tmp / "sparse"):
            if name != "0":
                shutil.move(str(tmp / "sparse" / name), str(tmp / "sparse" / "0" / name))
        for extra in ("stereo", "run-colmap-geometric.sh", "run-colmap-photometric.sh"):
            p = tmp / extra
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
        (tmp / ".key").write_text(key)
    return out_dir
