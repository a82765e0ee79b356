"""`warpsky view` (warpsky.viewer): camera conversion, frame sizes, and the page in a real browser.

The browser test starts `warpsky view` on the tiny render run as a subprocess and drives Debian's
headless chromium through Playwright (tools/viewer_browser.py): it waits for frames by the
panel's frame counter and compares screenshots of the canvas. Outside CI it skips when no
chromium is installed; in CI (.ci/run installs it) a missing chromium fails.
"""

import importlib.util
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from warpsky.novel.sources import photo_appearance
from warpsky.skyio import write_cubemap
from warpsky.model import open_run
from warpsky.viewer import RunScene, camera_matrices, render_size

# the viewer is an extra (warpsky[viewer], in the test extra too): without viser, as on the GPU
# machine, the module skips and the other tests still run
vtf = pytest.importorskip("viser.transforms", reason="the viewer needs viser: pip install 'warpsky[viewer]'")

_PATH = Path(__file__).resolve().parents[1] / "tools" / "viewer_browser.py"
_spec = importlib.util.spec_from_file_location("viewer_browser", _PATH)
vb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vb)


def test_camera_matrices_reproduce_a_scene_camera(render_run):
    """viser's pose of a scene camera (its camera-to-world rotation as wxyz, by viser's own
    transforms, and its centre) maps back to that camera's viewmat, and K to its focal length."""
    run = open_run(render_run)
    v = run.scene.views[0]
    R = v.viewmat[:3, :3].double().numpy()
    wxyz = vtf.SO3.from_matrix(R.T).wxyz
    fov = 2 * np.arctan(v.height / (2 * float(v.K[1, 1])))
    viewmat, K = camera_matrices(wxyz, v.camera_center.double().numpy(), fov, v.width, v.height)
    np.testing.assert_allclose(viewmat, v.viewmat.double().numpy(), atol=1e-5)
    np.testing.assert_allclose(K[1, 1], float(v.K[1, 1]), rtol=1e-6)
    np.testing.assert_allclose(K[:2, 2], [v.width / 2, v.height / 2])


def test_camera_matrices_put_the_look_direction_at_the_centre():
    wxyz = vtf.SO3.from_rpy_radians(0.3, -0.7, 1.1).wxyz
    position = np.array([1.0, -2.0, 0.5])
    viewmat, K = camera_matrices(wxyz, position, np.pi / 3, 200, 100)
    forward = vtf.SO3(wxyz).as_matrix()[:, 2]  # the camera's +z (OpenCV: forward) in world axes
    p = viewmat @ np.append(position + 3 * forward, 1.0)
    np.testing.assert_allclose(p[:3], [0, 0, 3], atol=1e-12)
    top = viewmat @ np.append(position + forward + np.tan(np.pi / 6) * vtf.SO3(wxyz).as_matrix()[:, 1], 1.0)
    np.testing.assert_allclose((K @ top[:3])[1] / top[2], 100.0)  # half the vertical fov: the bottom edge (y down)


def test_render_size_caps_the_longer_side():
    assert render_size(1920, 1080, 1280) == (1280, 720)
    assert render_size(640, 400, 1280) == (640, 400)
    assert render_size(400, 1000, 500) == (200, 500)
    assert render_size(3000, 2, 100) == (100, 1)


def test_run_scene_frames_match_the_baked_render(render_run):
    """RunScene's frame of a scene camera is the baked render of that photo's appearance, and
    the A-to-B mix keeps its ends."""
    scene = RunScene(render_run)
    run = open_run(render_run)
    v = run.scene.views[1]
    a, b = (scene.photo(run.scene.views[i].image_path) for i in (1, 2))
    assert scene.mix(a, b, 0.0) is a and scene.mix(a, b, 1.0) is b
    half = scene.mix(a, b, 0.5)
    torch.testing.assert_close(half.l_s, (a.l_s + b.l_s) / 2)
    frame = scene.render(scene.bake(a), v.viewmat.numpy(), v.K.numpy(), v.width, v.height)
    expected = run.model.bake(photo_appearance(run, v.image_path)).render(
        {"viewmat": v.viewmat, "K": v.K, "width": v.width, "height": v.height})["image"]
    assert frame.dtype == np.uint8 and frame.shape == (v.height, v.width, 3)
    np.testing.assert_array_equal(frame, (expected.clamp(0, 1) * 255).round().to(torch.uint8).numpy())


#: how long the frames must stop after a drag before the camera counts as at rest [s]. viser's
#: camera controls ease the camera to where the drag left it (smooth damping) and send each
#: step; the last ones move it by less than a pixel, and on a loaded machine, where the browser
#: draws slowly, they can come more than a second apart, so the comparisons below wait for the
#: camera first.
CAMERA_REST_S = 3.0


def mean_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b).mean())


def test_switching_the_sky_back_gives_the_same_frame(render_run, tmp_path):
    """The viewer's sequence of the browser test (the A-to-B mix, an explicit sky, the mix again),
    on the server side: the frame comes back bit for bit, and the explicit sky changed it."""
    sky = tmp_path / "sky.exr"
    write_cubemap(sky, np.full((6, 3, 8, 8), 0.8, np.float32), layout="cross")
    scene, run = RunScene(render_run), open_run(render_run)
    v = run.scene.views[0]
    a, b = (scene.photo(run.scene.views[i].image_path) for i in (1, 2))

    def frame(appearance):
        return scene.render(scene.bake(appearance), v.viewmat.numpy(), v.K.numpy(), v.width, v.height)

    mixed = frame(scene.mix(a, b, 0.5))
    skied = frame(scene.with_sky(scene.mix(a, b, 0.5), scene.load_cubemap(sky)))
    assert mean_diff(skied, mixed) > 5
    np.testing.assert_array_equal(frame(scene.mix(a, b, 0.5)), mixed)


# Why "predicted sky again" is compared to 1 level and not exactly: on 2026-12-21 it came 1
# level off in 14.2 % of the pixels in 2 of 23 runs (one a fresh clone's CI run), both times with
# the same 76,708 mismatched values at the same places (the first at columns 79, 99, 119 of the
# top row: every 20 canvas pixels, an 8-pixel JPEG block of the 320 x 180 frame drawn 2.5x
# larger). A fixed second image, not noise: not the camera (which would move the pattern) and not the
# server, whose frames of that sequence (mix, explicit sky, mix again) are bit-identical
# (test_switching_the_sky_back_gives_the_same_frame; and 20 renders in the main thread and a
# worker were too). So the browser shows the same JPEG frame in one of two decodings (which of
# Chromium's decoding paths, not established), 1 level apart.


@pytest.fixture
def chromium():
    path = vb.chromium_path()
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing in CI: .ci/run installs it (apt-get install -y chromium)")
        pytest.skip("no chromium on this machine (apt-get install chromium); the viewer's browser test needs it")
    return path


def test_viewer_in_a_browser(render_run, chromium, tmp_path):
    """The page shows rendered frames; they change when the camera moves (Reset camera brings the
    first view back), when photo A, the A-to-B slider or an uploaded photo sets the appearance,
    and when an explicit sky replaces the predicted one (switching back gives the earlier frame
    again)."""
    colours = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9],
                        [0.9, 0.9, 0.1], [0.1, 0.9, 0.9], [0.9, 0.1, 0.9]], np.float32)
    sky = tmp_path / "sky.exr"
    write_cubemap(sky, np.ascontiguousarray(np.broadcast_to(colours[:, :, None, None], (6, 3, 8, 8))), layout="cross")
    run = open_run(render_run)
    test_photo = next(v for v in run.scene.views if v.split == "test")

    with vb.viewer_server(render_run, "--max-side", "320") as url, vb.browser_page(url, 800, 450, 30_000) as page:
        n = vb.wait_for_frames(page)
        vb.dismiss_notifications(page)
        n = vb.wait_for_frames(page, after=0)
        first = vb.canvas_shot(page)
        assert first.std() > 10, "the frame is uniform"
        assert len(np.unique(first.reshape(-1, 3), axis=0)) > 100, "the frame has too few colours to be a render"
        assert (first.min(axis=-1) >= 250).mean() < 0.05, "the canvas is still mostly viser's white background"
        assert "320x180" in page.locator("text=/frame \\d+ ·/").first.inner_text()

        vb.drag(page, 120)
        n = vb.wait_for_frames(page, after=n, settle_s=CAMERA_REST_S)
        moved = vb.canvas_shot(page)
        assert mean_diff(moved, first) > 2, "the frame did not follow the camera"

        vb.click(page, "Reset camera")
        n = vb.wait_for_frames(page, after=n)
        # the browser rebuilds the camera from position, look-at and up: the same view to rounding
        assert mean_diff(vb.canvas_shot(page), first) < 0.05 * mean_diff(moved, first)
        vb.drag(page, 120)
        n = vb.wait_for_frames(page, after=n, settle_s=CAMERA_REST_S)
        moved = vb.canvas_shot(page)

        vb.choose(page, "Photo A", f"{test_photo.name} (test)")
        n = vb.wait_for_frames(page, after=n)
        photo = vb.canvas_shot(page)
        assert (photo != moved).any(), "another photo's appearance left the frame as it was"

        vb.fill(page, "A to B", "0.5")
        n = vb.wait_for_frames(page, after=n)
        mixed = vb.canvas_shot(page)
        assert (mixed != photo).any(), "the A-to-B slider left the frame as it was"

        vb.fill(page, "Cubemap file", str(sky))
        vb.click(page, "Load cubemap")
        n = vb.wait_for_frames(page, after=n)
        skied = vb.canvas_shot(page)
        assert mean_diff(skied, mixed) > 5, "the explicit sky did not replace the predicted one"

        vb.choose(page, "Sky", "predicted")
        n = vb.wait_for_frames(page, after=n)
        again = vb.canvas_shot(page)
        # the server sends the same frame again (bit-identical: test_switching_the_sky_back_...),
        # which the browser shows in one of two decodings (the comment above the chromium fixture)
        assert np.abs(again.astype(np.int16) - mixed).max() <= 1, "switching the sky back did not give the frame back"
        assert mean_diff(again, mixed) < 0.05 * mean_diff(skied, mixed)

        page.locator("input[type=file]").set_input_files(str(run.scene.views[2].image_path))
        n = vb.wait_for_frames(page, after=n)
        assert vb.field(page, "Photo A").input_value() == f"file: {run.scene.views[2].name}"
        assert (vb.canvas_shot(page) != mixed).any()


def test_render_size_shrinks_to_a_pixel_budget():
    assert render_size(1280, 720, 1280, max_pixels=1280 * 720 / 4) == (640, 360)
    assert render_size(1280, 720, 640, max_pixels=1e9) == (640, 360)
    assert render_size(1280, 720, 1280, max_pixels=1.0) == (320, 180)  # never below a quarter of the sides
    assert render_size(400, 100, 400, max_pixels=1.0) == (128, 32)  # nor 32 px on the short side
    assert render_size(20, 10, 1280, max_pixels=1.0) == (20, 10)  # nor above the canvas


def test_sigterm_stops_the_viewer_with_one_line(render_run, tmp_path):
    """`kill` of a serving `warpsky view`: the command's cleanup runs (Terminated, warpsky.cli)
    and it ends with status 143 and one line, no C stack trace (warpsky.data.colmap.import_pycolmap)."""
    script = Path(sys.executable).with_name("warpsky")
    proc = subprocess.Popen([str(script), "view", str(render_run), "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in proc.stdout:  # up to the URL: the server is up
            lines.append(line)
            if "at http://" in line:
                break
        assert proc.poll() is None, "".join(lines)
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=60)[0]
    finally:
        proc.kill()
    assert proc.returncode == 143, lines + [rest]
    assert "warpsky view: terminated (SIGTERM)" in rest.splitlines() and "stack trace" not in rest, rest
