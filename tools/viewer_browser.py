"""Drive `warpsky view` in headless chromium (Playwright): screenshots and the viewer's frame rate.

    python tools/viewer_browser.py RUN_DIR --screenshot docs/images/viewer.png
    python tools/viewer_browser.py RUN_DIR --fps 20 --size 1280x720     # frame rate while the camera moves
    python tools/viewer_browser.py RUN_DIR --render-only 5 --size 1280x720   # the model's part of a frame, no browser

Starts `warpsky view RUN_DIR --port 0` as a subprocess (stopped on exit, whatever happens), opens
the page in Debian's chromium (software WebGL: SwiftShader) and waits for rendered frames by the
frame counter the panel shows. tests/test_viewer.py uses the same helpers.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

#: the system chromium, as Debian installs it (Playwright's own browser downloads are not used).
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--disable-background-networking"]
#: seconds to wait for the server's URL line (it opens the run and compiles the kernels first).
START_TIMEOUT = 180.0


def chromium_path() -> str | None:
    """The chromium executable: CHROMIUM, else one on PATH, else None."""
    if os.access(CHROMIUM, os.X_OK):
        return CHROMIUM
    return shutil.which("chromium")


@contextlib.contextmanager
def viewer_server(run_dir: str | os.PathLike, *extra: str, timeout: float = START_TIMEOUT):
    """Run `warpsky view RUN_DIR --port 0 EXTRA...`; yield its URL; always stop it (SIGINT, then
    SIGKILL of its process group). RuntimeError with its output if no URL came in ``timeout`` s."""
    script = Path(sys.executable).with_name("warpsky")  # the console script of this environment
    cmd = [str(script if script.exists() else shutil.which("warpsky")), "view", str(run_dir), "--port", "0", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    try:
        os.set_blocking(proc.stdout.fileno(), False)
        deadline, url = time.monotonic() + timeout, None
        while url is None:
            line = proc.stdout.readline()
            if line:
                lines.append(line)
                m = re.search(r"at (http://\S+)", line)
                url = m.group(1) if m else None
                continue
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"`{' '.join(cmd)}` gave no URL (exit {proc.poll()}):\n{''.join(lines)}")
            time.sleep(0.1)
        yield url
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        proc.stdout.close()


@contextlib.contextmanager
def browser_page(url: str, width: int, height: int, timeout_ms: float = 60_000):
    """A chromium page of ``width`` x ``height`` CSS px opened at ``url``; closed afterwards."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS, timeout=timeout_ms)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.set_default_timeout(timeout_ms)
            page.goto(url)
            yield page
        finally:
            browser.close()


def dismiss_notifications(page) -> None:
    """Close the toasts viser shows (e.g. "Software WebGL rendering detected")."""
    buttons = page.locator(".mantine-Notification-closeButton").all()
    for button in buttons:
        button.click()
    if buttons:
        time.sleep(1.0)  # let them fade out


def frame_count(page) -> int:
    """The frame counter in the panel's readout ("frame N · ..."), 0 before the first frame."""
    text = page.locator("text=/frame \\d+ ·/").first
    if text.count() == 0:
        return 0
    return int(re.search(r"frame (\d+)", text.inner_text()).group(1))


def wait_for_frames(page, after: int = 0, settle_s: float = 1.0, timeout_s: float = 60.0) -> int:
    """Wait until the counter is past ``after`` and has not moved for ``settle_s`` s (the last
    frame drawn); return it. TimeoutError when no new frame comes in ``timeout_s`` s."""
    deadline = time.monotonic() + timeout_s
    last, since = frame_count(page), time.monotonic()
    while True:
        time.sleep(0.1)
        n = frame_count(page)
        if n != last:
            last, since = n, time.monotonic()
        elif last > after and time.monotonic() - since >= settle_s:
            return last
        if time.monotonic() > deadline:
            raise TimeoutError(f"no frame after frame {after} within {timeout_s:.0f} s (counter at {last})")


def drag(page, dx: float, dy: float = 0.0, steps: int = 10) -> None:
    """Drag the mouse across the 3D canvas from its left third (orbits the camera)."""
    box = page.locator("canvas").first.bounding_box()
    x, y = box["x"] + box["width"] / 3, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + dx, y + dy, steps=steps)
    page.mouse.up()


def field(page, label: str):
    """The visible input of the panel row labelled ``label`` (a dropdown's box, a text field, a
    slider's number box). viser's labels name no input, so the row is found from the label up."""
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/../../..').locator("input:visible").first


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the panel's dropdown labelled ``label``."""
    field(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def fill(page, label: str, text: str) -> None:
    """Type ``text`` into the panel's input labelled ``label`` and press Enter (viser sends it)."""
    box = field(page, label)
    box.fill(text)
    box.press("Enter")


def click(page, button: str) -> None:
    """Press the panel's button named ``button``."""
    page.get_by_role("button", name=button, exact=True).click()


#: CSS px the panel (and a margin) takes at the right of the page.
PANEL_WIDTH = 360


def canvas_shot(page):
    """uint8 [H, W, 3] screenshot of the canvas left of the panel (at most its left half)."""
    import io

    import numpy as np
    from PIL import Image

    box = page.locator("canvas").first.bounding_box()
    clip = {"x": box["x"], "y": box["y"], "width": min(box["width"] / 2, box["width"] - PANEL_WIDTH), "height": box["height"]}
    return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=clip))).convert("RGB"))


def write_small_png(png: bytes, path: str, colours: int = 128) -> None:
    """Write a screenshot as a palette PNG of ``colours`` colours (a small file for the docs)."""
    import io

    from PIL import Image

    Image.open(io.BytesIO(png)).convert("RGB").quantize(colours, dither=Image.Dither.NONE).save(path, optimize=True)


def measure_fps(page, seconds: float) -> dict:
    """Keep dragging the camera for ``seconds`` s; frames the server sent per second and the
    panel's own readout (median render + encode time of its last frames)."""
    start, t0 = wait_for_frames(page), time.monotonic()
    while time.monotonic() - t0 < seconds:
        drag(page, 40, 0, steps=4)
        drag(page, -40, 0, steps=4)
    n = frame_count(page)
    elapsed = time.monotonic() - t0
    readout = page.locator("text=/frame \\d+ ·/").first.inner_text()
    return {"frames": n - start, "seconds": elapsed, "fps": (n - start) / elapsed, "readout": readout}


def frame_seconds(run_dir: str, width: int, height: int, device: str, repeats: int = 5) -> list[float]:
    """Seconds per frame of the viewer's model work alone (RunScene.render of the first photo's
    baked appearance from the home camera at ``width`` x ``height``), after one warm-up frame."""
    import numpy as np

    from warpsky.viewer import RunScene, rotation_camera_matrices

    scene = RunScene(run_dir, device)
    home = scene.home()
    baked = scene.bake(scene.photo(next(iter(scene.photos.values()))))
    forward = home["look_at"] - home["position"]
    z = forward / np.linalg.norm(forward)
    x = np.cross(-home["up"], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)  # camera-to-world, OpenCV axes, as viser's camera
    viewmat, K = rotation_camera_matrices(R, home["position"], home["fov"], width, height)
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        scene.render(baked, viewmat, K, width, height)
        times.append(time.perf_counter() - t0)
    return times[1:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--size", default="1280x720", help="browser viewport WxH in CSS px (default 1280x720)")
    ap.add_argument("--screenshot", help="write a PNG of the whole page here after the first frames")
    ap.add_argument("--fps", type=float, metavar="SECONDS", help="measure the frame rate while dragging for SECONDS")
    ap.add_argument("--orbit", type=float, default=0.0, help="drag this many px before the screenshot")
    ap.add_argument("--render-only", type=int, metavar="FRAMES",
                    help="no browser: time FRAMES frames of the model work alone at --size (median printed)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    width, height = (int(v) for v in args.size.split("x"))
    if args.render_only:
        import statistics

        times = frame_seconds(args.run_dir, width, height, args.device, args.render_only)
        ms = 1000 * statistics.median(times)
        print(f"{width}x{height} on {args.device}: {ms:.0f} ms per frame (median of {len(times)}), {1000 / ms:.2f} FPS")
        return 0
    if chromium_path() is None:
        raise SystemExit("no chromium: apt-get install chromium")
    with viewer_server(args.run_dir, "--device", args.device, "--max-side", str(max(width, height))) as url:
        with browser_page(url, width, height) as page:
            n = wait_for_frames(page)
            dismiss_notifications(page)
            if args.orbit:
                drag(page, args.orbit)
                n = wait_for_frames(page, after=n)
            if args.screenshot:
                write_small_png(page.screenshot(), args.screenshot)
                print(f"wrote {args.screenshot} (frame {n})")
            if args.fps:
                print(measure_fps(page, args.fps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
