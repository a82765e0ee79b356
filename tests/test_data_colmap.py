import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from shared_data import STATUE, need, write_tiny_model
from warpsky.data import colmap


@pytest.mark.parametrize("text", [False, True], ids=["binary", "text"])
def test_model_cameras_poses_points_by_value(tmp_path, text):
    poses = write_tiny_model(tmp_path / "m", text=text)
    assert colmap.find_model_format(tmp_path / "m") == ("txt" if text else "bin")
    rec = colmap.read_model(tmp_path / "m")
    for im in rec.images.values():
        V = colmap.viewmat(im)
        np.testing.assert_allclose(V[:3], poses[im.name], atol=1e-12)
        np.testing.assert_array_equal(V[3], [0, 0, 0, 1])
    K = colmap.pinhole_K(rec.cameras[1])
    np.testing.assert_allclose(K, [[50, 0, 20], [0, 52, 15], [0, 0, 1]])
    xyz, rgb = colmap.sparse_points(rec)
    order = np.argsort(xyz[:, 0] + 10 * xyz[:, 1])
    np.testing.assert_allclose(xyz[order], [[0, 0, 0], [1, 0, 0.5], [0, 1, -0.5]], atol=1e-6)
    np.testing.assert_allclose(rgb[order], [[1, 0, 0], [0, 1, 0], [0, 0, 0.2]], atol=1e-6)
    assert xyz.dtype == np.float32 and rgb.dtype == np.float32


@pytest.mark.parametrize(
    "model,params,K",
    [
        ("SIMPLE_PINHOLE", (40.0, 20.0, 15.0), [[40, 0, 20], [0, 40, 15]]),
        ("SIMPLE_RADIAL", (40.0, 19.5, 15.5, 0.0), [[40, 0, 19.5], [0, 40, 15.5]]),
        ("RADIAL", (41.0, 20.0, 15.0, 0.0, 0.0), [[41, 0, 20], [0, 41, 15]]),
        ("OPENCV", (40.0, 42.0, 20.0, 15.0, 0, 0, 0, 0), [[40, 0, 20], [0, 42, 15]]),
    ],
)
def test_pinhole_equivalent_models_give_K(tmp_path, model, params, K):
    write_tiny_model(tmp_path / "m", model=model, params=params)
    rec = colmap.read_model(tmp_path / "m")
    assert not colmap.is_distorted(rec)
    np.testing.assert_allclose(colmap.pinhole_K(rec.cameras[1])[:2], K)


@pytest.mark.parametrize(
    "model,params",
    [("SIMPLE_RADIAL", (40.0, 20.0, 15.0, -0.1)), ("RADIAL", (40.0, 20.0, 15.0, 0.0, 0.02)),
     ("OPENCV", (40.0, 40.0, 20.0, 15.0, 0.1, 0, 0, 0))],
)
def test_distorted_models_are_rejected_with_how_to(tmp_path, model, params):
    write_tiny_model(tmp_path / "m", model=model, params=params)
    rec = colmap.read_model(tmp_path / "m")
    assert colmap.is_distorted(rec)
    with pytest.raises(colmap.DistortedCameraError, match=r"warpsky prepare.*undistort_cache"):
        colmap.pinhole_K(rec.cameras[1])


def test_missing_and_malformed_models_name_the_folder(tmp_path):
    with pytest.raises(colmap.ColmapModelError, match="does not exist"):
        colmap.read_model(tmp_path / "nope")
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "cameras.bin").write_bytes(b"")
    with pytest.raises(colmap.ColmapModelError, match=r"half.*needs cameras, images and points3D"):
        colmap.read_model(tmp_path / "half")
    write_tiny_model(tmp_path / "bad")
    (tmp_path / "bad" / "images.bin").write_bytes(b"\x07garbage")
    with pytest.raises(colmap.ColmapModelError, match=r"cannot read the COLMAP model in .*bad"):
        colmap.read_model(tmp_path / "bad")


def test_statue_undistortion_cache(tmp_path):
    """SIMPLE_RADIAL k1 = -0.705 at 800x1200 -> PINHOLE 813x1252 (as in ../shared/data/README.md),
    done once: the second call finds the cache."""
    import pycolmap

    need(STATUE)
    rec = pycolmap.Reconstruction(str(STATUE / "sparse" / "0"))
    keep = sorted(rec.reg_frame_ids())[:3]
    for f in sorted(rec.reg_frame_ids())[3:]:
        rec.deregister_frame(f)
    (tmp_path / "sub").mkdir()
    rec.write(tmp_path / "sub")
    out = colmap.undistort(tmp_path / "sub", STATUE / "images", tmp_path / "cache")
    ud = colmap.read_model(out / "sparse" / "0")
    cam = next(iter(ud.cameras.values()))
    assert (cam.model.name, cam.width, cam.height) == ("PINHOLE", 813, 1252)
    np.testing.assert_allclose(colmap.pinhole_K(cam), [[2544.429156, 0, 406.5], [0, 2544.429156, 626], [0, 0, 1]], rtol=1e-6)
    assert len(list((out / "images").iterdir())) == len(keep)
    stamp = (out / ".key").stat().st_mtime_ns
    t0 = time.perf_counter()
    colmap.undistort(tmp_path / "sub", STATUE / "images", tmp_path / "cache")
    assert time.perf_counter() - t0 < 0.5
    assert (out / ".key").stat().st_mtime_ns == stamp


@pytest.mark.parametrize("through_warpsky", [True, False], ids=["import_pycolmap", "bare import"])
def test_sigterm_after_pycolmap_ends_quietly(through_warpsky):
    """pycolmap's first import installs glog's crash handler, which prints a C stack trace for a
    SIGTERM; through :func:`warpsky.data.colmap.import_pycolmap` SIGTERM ends the process quietly
    (status -15). The bare import shows what it guards against."""
    code = ("import os, signal, time\n"
            + ("from warpsky.data.colmap import import_pycolmap\nimport_pycolmap()\n" if through_warpsky
               else "import pycolmap\n")
            + "os.kill(os.getpid(), signal.SIGTERM)\ntime.sleep(5)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGTERM
    assert ("SIGTERM" in done.stderr and "stack trace" in done.stderr) != through_warpsky, done.stderr
