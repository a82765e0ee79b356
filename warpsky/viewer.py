"""``warpsky view``: an interactive web viewer of a trained run, served by viser.

The browser sends its camera (position, orientation, vertical field of view, canvas size); the
server renders the run's **baked** Gaussians from it (:meth:`warpsky.model.SplatModel.bake`: the
appearance MLP runs once per appearance change, a frame is then rasterisation plus a cubemap
lookup) and sends the frame back as the page's background image. The panel picks the appearance
(photo A, photo B and a slider between their embeddings; a photo file by path or upload), the
sky (the predicted one or an explicit cubemap file) and the render size, and shows the frame
rate. See docs/rendering.md ("Viewer").

Everything that touches the trained run goes through :class:`RunScene`; the rest only sees
appearances (opaque), :class:`~warpsky.model.Baked` and uint8 images.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from pathlib import Path

import numpy as np
import torch

from warpsky.novel import sources
from warpsky.novel.cameras import scene_up
from warpsky.model import open_run

#: the sky control's two choices.
SKY_PREDICTED, SKY_CUBEMAP = "predicted", "cubemap file"
#: frames whose times the frame-rate readout takes the median of.
FPS_WINDOW = 10
#: while the camera moves, frames shrink (aspect kept) to come at least this often per second...
MOVING_FPS = 10.0
#: ...and the full-size frame follows once the camera has rested this long (seconds).
REST_SECONDS = 0.3
#: a shrunk frame keeps at least this fraction of the full frame's sides (the fixed cost of a
#: frame makes smaller ones little faster)...
MIN_MOVING_SCALE = 0.25
#: ...and at least this many px on its shorter side.
MIN_MOVING_SIDE = 32


class RunScene:
    """A trained run as the viewer needs it: its photos, appearances, baking and frames.

    The only place that opens the run folder and calls the model (so one class changes when the
    run-loading API does). Appearances are opaque values passed back into :meth:`mix`,
    :meth:`with_sky` and :meth:`bake`; None stands for a run that models no appearance.
    ``backend`` segments photos that are not in the scene (as ``warpsky render --backend``).
    """

    def __init__(self, run_dir: str | os.PathLike, device: str = "cpu", backend=None):
        self._run = open_run(run_dir, device)
        self._backend = backend
        run, model = self._run, self._run.model
        #: label -> path of every photo of the scene, training photos first, in scene order.
        self.photos = {v.name: v.image_path for v in run.scene.views if v.split == "train"}
        self.photos.update({f"{v.name} (test)": v.image_path for v in run.scene.views if v.split != "train"})
        #: whether appearances depend on the photo (False: baseline, or appearance modelling off).
        self.models_appearance = model.models_appearance
        #: whether the run has a sky module (an explicit cubemap can replace its sky).
        self.has_sky = model.has_sky
        self.num_gaussians = model.num_gaussians

    @torch.no_grad()
    def photo(self, path: str | os.PathLike):
        """Appearance of the photo at ``path`` (in the scene or not; another size is scaled to the
        scene size of the closest aspect ratio). ValueError/FileNotFoundError naming the photo."""
        return sources.photo_appearance(self._run, path, backend=self._backend, resize=True)

    @torch.no_grad()
    def mix(self, a, b, t: float):
        """The appearance of embeddings (1 - t) a + t b (l_s and l_b; the neural sky of the mix)."""
        if not self.models_appearance or t == 0:
            return a
        if t == 1:
            return b
        return sources.mix(self._run.model, a, b, t)

    def load_cubemap(self, path: str | os.PathLike) -> torch.Tensor:
        """An explicit sky file (EXR, HDR, PNG; any layout warpsky.skyio reads) as the model's
        cubemap [6,3,L,L]. ValueError/FileNotFoundError naming the file."""
        if not self.has_sky:
            raise ValueError("this run has no sky module (a baseline or no_sky_module run): no cubemap can replace its sky")
        return sources.load_sky(path, self._run.cfg.model.cubemap_size)

    @torch.no_grad()
    def with_sky(self, appearance, cubemap: torch.Tensor):
        """``appearance`` with the explicit sky ``cubemap`` [6,3,L,L] (background and fine sky input)."""
        return sources.sky_appearance(self._run, cubemap, base=appearance)

    @torch.no_grad()
    def bake(self, appearance):
        """The Gaussians with ``appearance`` baked in (:class:`~warpsky.model.Baked`; None: the
        run's one look, for a run that models no appearance)."""
        model = self._run.model
        if appearance is None and model.networks is not None:
            appearance = sources.fixed_appearance(model)
        return model.bake(appearance)

    @torch.no_grad()
    def render(self, baked, viewmat: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
        """uint8 [height, width, 3] frame of ``baked`` from ``viewmat`` [4,4] world-to-camera
        (OpenCV axes) and ``K`` [3,3] pixels, over its sky (or background colour)."""
        dev = self._run.model.device
        view = {"viewmat": torch.as_tensor(viewmat, dtype=torch.float32, device=dev),
                "K": torch.as_tensor(K, dtype=torch.float32, device=dev), "width": width, "height": height}
        image = baked.render(view)["image"]
        return (image.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()

    def home(self) -> dict:
        """The first training camera: ``position`` [3], ``look_at`` [3] (the sparse points'
        median), ``up`` [3] (the scene's up), ``fov`` vertical field of view [rad]."""
        scene = self._run.scene
        v = scene.views[scene.indices("train")[0]]
        return {"position": v.camera_center.double().numpy(), "look_at": scene.points.double().median(0).values.numpy(),
                "up": scene_up(scene).numpy(), "fov": 2 * float(np.arctan(v.height / (2 * float(v.K[1, 1]))))}


def camera_matrices(wxyz, position, fov: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(viewmat [4,4] world-to-camera, K [3,3]) of a viser camera: orientation ``wxyz`` (the
    camera-to-world rotation, OpenCV camera axes: x right, y down, z forward), ``position`` [3]
    in world units, vertical field of view ``fov`` [rad], an image of ``width`` x ``height`` px
    with square pixels and the principal point at its centre."""
    w, x, y, z = (float(c) for c in np.asarray(wxyz) / np.linalg.norm(wxyz))
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return rotation_camera_matrices(R, position, fov, width, height)


def rotation_camera_matrices(R, position, fov: float, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`camera_matrices` with the camera-to-world rotation as a matrix ``R`` [3,3]."""
    R = np.asarray(R, dtype=np.float64)
    viewmat = np.eye(4)
    viewmat[:3, :3] = R.T
    viewmat[:3, 3] = -R.T @ np.asarray(position, dtype=np.float64)
    f = height / (2 * np.tan(fov / 2))
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    return viewmat, K


def render_size(canvas_width: int, canvas_height: int, max_side: int, max_pixels: float | None = None) -> tuple[int, int]:
    """The frame size for a canvas: its own, scaled down (aspect kept) so the longer side is at
    most ``max_side`` px and, when given, width x height at most ``max_pixels`` (but the sides
    no less than MIN_MOVING_SCALE of that size and the shorter one no less than MIN_MOVING_SIDE
    px, or the canvas's); at least 1 x 1."""
    s = min(1.0, max_side / max(canvas_width, canvas_height))
    if max_pixels is not None and canvas_width * canvas_height * s * s > max_pixels:
        floor = min(s, max(MIN_MOVING_SCALE * s, MIN_MOVING_SIDE / min(canvas_width, canvas_height)))
        s = max(floor, (max_pixels / (canvas_width * canvas_height)) ** 0.5)
    return max(1, round(canvas_width * s)), max(1, round(canvas_height * s))


class Viewer:
    """The panel and the render loop of one viser server over one :class:`RunScene`.

    One worker thread does all the model work: it loads the photo and sky files asked for, rebakes
    when the appearance controls changed (coalescing changes that came meanwhile) and renders
    each client whose camera moved, from its newest camera only. While a camera moves, its
    frames shrink to what the measured render rate gives at MOVING_FPS; REST_SECONDS after the
    last move comes the full-size frame. The GUI callbacks only record what changed and wake it.
    """

    def __init__(self, server, scene: RunScene, max_side: int = 1280, cubemap: str | None = None):
        self.server, self.scene = server, scene
        self._wake = threading.Event()
        self._lock = threading.Lock()  # guards the jobs and the client records below
        self._jobs: deque = deque()  # file loads for the worker, in order
        self._dirty_clients: set[int] = set()  # clients to render now
        self._ready: set[int] = set()  # clients whose camera has arrived
        self._moved: dict[int, float] = {}  # client -> time of its last camera move
        self._coarse: set[int] = set()  # clients showing a shrunk frame
        self._pixel_rate: float | None = None  # rendered pixels per second, smoothed
        self._appearance_dirty = True
        self._running = True
        self._cache: dict[str, object] = {}  # photo label -> appearance
        self._files: dict[str, Path] = {}  # label of a loaded photo file -> path
        self._cubemap: torch.Tensor | None = None
        self._baked = None
        self.frames = 0
        self._times: deque[float] = deque(maxlen=FPS_WINDOW)
        self._last_size: tuple[int, int] | None = None
        self._upload_dir = tempfile.TemporaryDirectory(prefix="warpsky-view-")
        self._build_gui(max_side)
        self._set_home()
        if cubemap is not None:
            self._submit(self._load_cubemap, cubemap)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(lambda client: self._discard(client.client_id))
        self._worker = threading.Thread(target=self._loop, name="warpsky-view-render", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ panel

    def _build_gui(self, max_side: int) -> None:
        gui, scene = self.server.gui, self.scene
        labels = list(scene.photos)
        self.stats = gui.add_markdown("waiting for the browser's camera")
        self.status = gui.add_markdown(f"{scene.num_gaussians:,} Gaussians")
        with gui.add_folder("Appearance"):
            self.photo_a = gui.add_dropdown("Photo A", labels, initial_value=labels[0])
            self.photo_b = gui.add_dropdown("Photo B", labels, initial_value=labels[min(1, len(labels) - 1)])
            self.mix = gui.add_slider("A to B", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.photo_path = gui.add_text("Photo file", initial_value="", hint="a photo on the server's disk")
            self.load_photo = gui.add_button("Load photo as A")
            self.upload_photo = gui.add_upload_button("Upload photo as A", mime_type="image/*")
            if not scene.models_appearance:
                gui.add_markdown("This run models no appearance: every photo gives the same look.")
                for h in (self.photo_a, self.photo_b, self.mix, self.photo_path, self.load_photo, self.upload_photo):
                    h.disabled = True
        with gui.add_folder("Sky"):
            self.sky = gui.add_dropdown("Sky", [SKY_PREDICTED, SKY_CUBEMAP], initial_value=SKY_PREDICTED)
            self.cubemap_path = gui.add_text("Cubemap file", initial_value="", hint="EXR, HDR or PNG cubemap on the server")
            self.load_cube = gui.add_button("Load cubemap")
            if not scene.has_sky:
                gui.add_markdown("This run has no sky module: it is shown over its background colour.")
                for h in (self.sky, self.cubemap_path, self.load_cube):
                    h.disabled = True
        with gui.add_folder("View"):
            self.max_side = gui.add_slider("Max side (px)", min=min(16, max_side), max=max(2048, max_side), step=16,
                                           initial_value=max_side)
            self.reset = gui.add_button("Reset camera")

        for h in (self.photo_a, self.photo_b, self.mix, self.sky):
            h.on_update(lambda _: self._appearance_changed())
        self.max_side.on_update(lambda _: self._all_clients_dirty())
        self.load_photo.on_click(lambda _: self._submit(self._add_photo_file, self.photo_path.value.strip()))
        self.upload_photo.on_upload(lambda _: self._submit(self._upload, self.upload_photo.value))
        self.load_cube.on_click(lambda _: self._submit(self._load_cubemap, self.cubemap_path.value.strip()))
        self.reset.on_click(lambda event: self._reset_camera(event.client))

    def _say(self, text: str) -> None:
        self.status.content = text

    def _add_photo_file(self, path: str | Path) -> None:
        """Check the photo by computing its appearance, list it in both dropdowns, make it A."""
        path = Path(path).expanduser()
        label = f"file: {path.name}"
        try:
            self._cache[label] = self.scene.photo(path)
        except (ValueError, FileNotFoundError, OSError) as exc:
            self._say(f"**photo not used**: {exc}")
            return
        self._files[label] = path
        options = list(self.scene.photos) + list(self._files)
        self.photo_a.options, self.photo_b.options = options, options
        self.photo_a.value = label
        self._appearance_changed()
        self._say(f"photo A: {path}")

    def _upload(self, uploaded) -> None:
        # keep the file's own name: a scene photo uploaded from elsewhere is recognised by name and bytes
        path = Path(self._upload_dir.name) / Path(uploaded.name).name
        path.write_bytes(uploaded.content)
        self._add_photo_file(path)

    def _load_cubemap(self, path: str) -> None:
        try:
            self._cubemap = self.scene.load_cubemap(path)
        except (ValueError, FileNotFoundError, OSError) as exc:
            self._say(f"**cubemap not used**: {exc}")
            return
        self.cubemap_path.value = path
        self._say(f"sky: {path}")
        self.sky.value = SKY_CUBEMAP
        self._appearance_changed()

    # ------------------------------------------------------------------ cameras and clients

    def _set_home(self) -> None:
        home = self.scene.home()
        self.server.scene.set_up_direction(home["up"])
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.up, cam.fov = home["position"], home["look_at"], home["up"], home["fov"]

    def _reset_camera(self, client) -> None:
        if client is None:
            return
        home = self.scene.home()
        with client.atomic():
            client.camera.position, client.camera.look_at = home["position"], home["look_at"]
            client.camera.up_direction, client.camera.fov = home["up"], home["fov"]

    def _connect(self, client) -> None:
        client.camera.on_update(lambda _: self._camera_moved(client.client_id))

    def _camera_moved(self, client_id: int) -> None:
        with self._lock:
            self._ready.add(client_id)
            self._dirty_clients.add(client_id)
            self._moved[client_id] = time.monotonic()
        self._wake.set()

    def _all_clients_dirty(self) -> None:
        with self._lock:
            self._dirty_clients.update(self._ready)
        self._wake.set()

    def _discard(self, client_id: int) -> None:
        with self._lock:
            for record in (self._dirty_clients, self._ready, self._coarse):
                record.discard(client_id)
            self._moved.pop(client_id, None)

    def _submit(self, job, *args) -> None:
        with self._lock:
            self._jobs.append((job, args))
        self._wake.set()

    def _appearance_changed(self) -> None:
        with self._lock:
            self._appearance_dirty = True
        self._wake.set()

    # ------------------------------------------------------------------ the worker

    def _appearance(self):
        def photo(label: str):
            if label not in self._cache:
                self._cache[label] = self.scene.photo(self.scene.photos[label])
            return self._cache[label]

        app = self.scene.mix(photo(self.photo_a.value), photo(self.photo_b.value), float(self.mix.value))
        if self.sky.value == SKY_CUBEMAP:
            if self._cubemap is None:
                self._say("**no cubemap loaded**: enter a file and press Load cubemap; showing the predicted sky")
            else:
                app = self.scene.with_sky(app, self._cubemap)
        return app

    def _rebake(self) -> None:
        try:
            self._baked = self.scene.bake(self._appearance())
        except (ValueError, FileNotFoundError, OSError) as exc:
            self._say(f"**appearance not changed**: {exc}")
        self._all_clients_dirty()

    def _render(self, client, moving: bool) -> None:
        """Send ``client`` a frame from its camera: shrunk when ``moving`` and the full size would
        come slower than MOVING_FPS. The readout: median time of the last frames of this size."""
        cam = client.camera
        budget = self._pixel_rate / MOVING_FPS if moving and self._pixel_rate else None
        w, h = render_size(cam.image_width, cam.image_height, int(self.max_side.value), budget)
        full = (w, h) == render_size(cam.image_width, cam.image_height, int(self.max_side.value))
        viewmat, K = camera_matrices(cam.wxyz, cam.position, cam.fov, w, h)
        t0 = time.perf_counter()
        image = self.scene.render(self._baked, viewmat, K, w, h)
        client.scene.set_background_image(image, format="jpeg", jpeg_quality=90)
        seconds = time.perf_counter() - t0
        rate = w * h / max(seconds, 1e-6)
        self._pixel_rate = rate if self._pixel_rate is None else 0.7 * self._pixel_rate + 0.3 * rate
        with self._lock:
            (self._coarse.discard if full else self._coarse.add)(client.client_id)
        if (w, h) != self._last_size:
            self._times.clear()
            self._last_size = (w, h)
        self._times.append(seconds)
        self.frames += 1
        ms = 1000 * statistics.median(self._times)
        self.stats.content = f"frame {self.frames} · {w}x{h} · {ms:.0f} ms · **{1000 / ms:.1f} FPS**"

    def _step(self) -> float:
        """One round of the worker: file jobs, a rebake, due frames. Returns how long it may
        sleep (seconds) before a shrunk frame is due for its full-size one."""
        while self._jobs:
            with self._lock:
                job, args = self._jobs.popleft()
            job(*args)
        with self._lock:
            rebake, self._appearance_dirty = self._appearance_dirty, False
        if rebake:
            self._rebake()
        if self._baked is None:
            return 0.5
        now = time.monotonic()
        with self._lock:
            rested = {c for c in self._coarse if now - self._moved.get(c, 0.0) >= REST_SECONDS}
            todo, self._dirty_clients = self._dirty_clients | rested, set()
            moved = dict(self._moved)
        clients = self.server.get_clients()
        for client_id in todo:
            if client_id in clients:
                self._render(clients[client_id], moving=now - moved.get(client_id, 0.0) < REST_SECONDS)
        with self._lock:
            waits = [self._moved.get(c, 0.0) + REST_SECONDS - time.monotonic() for c in self._coarse]
        return max(0.01, min(waits, default=0.5))

    def _loop(self) -> None:
        timeout = 0.5
        while self._running:
            self._wake.wait(timeout)
            self._wake.clear()
            try:
                timeout = self._step()
            except Exception as exc:  # keep serving: report it in the panel and on the terminal
                traceback.print_exc(file=sys.stderr)
                self._say(f"**error**: {type(exc).__name__}: {exc}")
                timeout = 0.5

    def close(self) -> None:
        """Stop the worker and remove uploaded files (the server is the caller's to stop)."""
        self._running = False
        self._wake.set()
        self._worker.join(timeout=10)
        self._upload_dir.cleanup()


def default_max_side(device: str) -> int:
    """The frame size limit a device starts with: 1280 px on a GPU, 480 px on the CPU (the
    CPU's single-threaded Warp kernels render a small run's 1280 x 720 frame in about 2 s)."""
    return 480 if torch.device(device).type == "cpu" else 1280


def serve(run_dir: str | os.PathLike, host: str = "127.0.0.1", port: int = 8080, device: str = "cpu",
          max_side: int | None = None, cubemap: str | None = None, backend=None) -> None:
    """Open ``run_dir`` and serve it at http://host:port until Ctrl-C (viser takes the next free
    port when ``port`` is taken, any free one for 0; the printed URL has the port in use)."""
    import viser

    scene = RunScene(run_dir, device, backend)
    server = viser.ViserServer(host=host, port=port, label="warpsky", verbose=False)
    viewer = Viewer(server, scene, max_side=max_side or default_max_side(device), cubemap=cubemap)
    print(f"warpsky view: {run_dir} at http://{host}:{server.get_port()} ({scene.num_gaussians:,} Gaussians, {device}); "
          "Ctrl-C stops",
          flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
        server.stop()
