"""Camera sets to render from: the scene's test or training views, a JSON file, or an orbit.

A camera is a dict: ``viewmat`` float32 [4,4] world-to-camera (OpenCV axes: x right, y down,
z forward), ``K`` float32 [3,3] pinhole intrinsics in pixels (pixel centres at +0.5), ``width``,
``height`` in pixels and ``name``. Scene views come at the run's training size.

JSON file: a list of objects ``{"viewmat": 4x4 nested list, "K": 3x3, "width": int,
"height": int}`` (an optional ``"name"``), in the units above. ``viewmat`` must be rigid (a
rotation, to RIGID_TOL, and a translation over the row 0 0 0 1) and ``K`` of the form
[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0: the rasteriser reads no scale, shear or
skew, so such a camera would render other than it says.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from warpsky.atomic import atomic_target
from warpsky.camera_pose import corrected_viewmat
from warpsky.data.scene import Scene

#: orbit frames when neither --frames nor an interpolation sets the number.
ORBIT_FRAMES = 60
#: largest |R^T R - I| entry of a camera file's rotation (float32 round trips give ~1e-7).
RIGID_TOL = 1e-3


def camera_form_fault(viewmat: torch.Tensor, K: torch.Tensor) -> str | None:
    """What keeps ``viewmat`` [4,4] and ``K`` [3,3] (finite) from being a rigid world-to-camera
    matrix and a pinhole matrix without skew (module doc), or None when they are."""
    rot = viewmat[:3, :3].double()
    error = (rot.T @ rot - torch.eye(3, dtype=torch.float64)).abs().max().item()
    det = torch.linalg.det(rot).item()
    if error > RIGID_TOL or det <= 0:
        return f"viewmat's 3x3 block is not a rotation (|R^T R - I| up to {error:.3g}, det {det:.3g})"
    if viewmat[3].tolist() != [0.0, 0.0, 0.0, 1.0]:
        return f"viewmat's last row must be 0 0 0 1, got {viewmat[3].tolist()}"
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2].tolist() != [0.0, 0.0, 1.0] or K[0, 0] <= 0 or K[1, 1] <= 0:
        return f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}"
    return None


def scene_cameras(scene: Scene, split: str, corrections: dict[int, torch.Tensor] | None = None) -> list[dict]:
    """The ``split`` ("test" or "train") views of ``scene`` as cameras (no photo is read), each
    view ``i`` in ``corrections`` (``TrainedRun.pose_corrections``: index -> ``pose_delta`` [6])
    under its corrected world-to-camera matrix (:func:`warpsky.camera_pose.corrected_viewmat`)."""
    ids = scene.indices(split)
    if not ids:
        raise ValueError(f"scene {scene.root} has no {split} photos; choose other --cameras")
    corrections = corrections or {}
    cams = []
    for i in ids:
        v = scene.views[i]
        viewmat = corrected_viewmat(v.viewmat, corrections[i].to(v.viewmat)) if i in corrections else v.viewmat
        cams.append({"viewmat": viewmat, "K": v.K, "width": v.width, "height": v.height, "name": v.name})
    return cams


def read_cameras_json(path: str | Path) -> list[dict]:
    """Cameras from a JSON file (module doc); ValueError naming the file and entry at fault."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"camera file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"camera file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, list) or not data:
        raise ValueError(f"camera file {path} must hold a non-empty list of cameras")
    cams = []
    for k, c in enumerate(data):
        where = f"camera file {path}, entry {k}"
        if not isinstance(c, dict) or not {"viewmat", "K", "width", "height"} <= set(c):
            raise ValueError(f"{where}: needs keys viewmat, K, width, height")
        try:
            viewmat, K = torch.tensor(c["viewmat"], dtype=torch.float32), torch.tensor(c["K"], dtype=torch.float32)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: viewmat and K must be numeric matrices ({exc})") from None
        if viewmat.shape != (4, 4) or K.shape != (3, 3):
            raise ValueError(f"{where}: viewmat must be 4x4 and K 3x3, got {list(viewmat.shape)} and {list(K.shape)}")
        if not (torch.isfinite(viewmat).all() and torch.isfinite(K).all()):
            raise ValueError(f"{where}: viewmat or K holds NaN or Inf")
        if fault := camera_form_fault(viewmat, K):
            raise ValueError(f"{where}: {fault}")
        w, h = c["width"], c["height"]
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            raise ValueError(f"{where}: width and height must be positive integers, got {w!r} and {h!r}")
        cams.append({"viewmat": viewmat, "K": K, "width": w, "height": h, "name": str(c.get("name", f"camera_{k}"))})
    return cams


def write_cameras_json(path: str | Path, cams: list[dict]) -> Path:
    """Write ``cams`` (module doc) to ``path`` in the JSON format :func:`read_cameras_json` reads
    (written to a temporary name, then renamed); returns the path."""
    data = [{"name": c["name"], "viewmat": c["viewmat"].tolist(), "K": c["K"].tolist(), "width": int(c["width"]),
             "height": int(c["height"])} for c in cams]
    path = Path(path)
    with atomic_target(path) as tmp:
        Path(tmp).write_text("[\n" + ",\n".join(json.dumps(c) for c in data) + "\n]\n")  # a camera a line
    return path


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """World-to-camera [4,4] (OpenCV axes) of a camera at ``eye`` [3] looking at ``target`` [3]
    with world ``up`` [3] pointing up in the image."""
    z = torch.nn.functional.normalize(target - eye, dim=0)
    x = torch.nn.functional.normalize(torch.linalg.cross(-up, z), dim=0)
    y = torch.linalg.cross(z, x)
    rot = torch.stack([x, y, z])
    vm = torch.eye(4, dtype=eye.dtype)
    vm[:3, :3], vm[:3, 3] = rot, -rot @ eye
    return vm


def scene_up(scene: Scene) -> torch.Tensor:
    """World up [3] float64 (unit): minus the mean image-down (y) axis of the training cameras."""
    train = [scene.views[i] for i in scene.indices("train")] or scene.views
    return torch.nn.functional.normalize(-torch.stack([v.viewmat[1, :3].double() for v in train]).mean(0), dim=0)


def orbit_cameras(scene: Scene, frames: int) -> list[dict]:
    """``frames`` cameras on a circle around the scene centre (median of the sparse points).

    Up is :func:`scene_up`; the circle lies at the training cameras' mean height above the centre
    and median horizontal distance from it, starts at the first training camera and turns once;
    intrinsics and size of the first training view.
    """
    if frames < 1:
        raise ValueError(f"an orbit needs >= 1 frame, got {frames}")
    train = [scene.views[i] for i in scene.indices("train")] or scene.views
    centre = scene.points.double().median(0).values
    up = scene_up(scene)
    offsets = torch.stack([v.camera_center.double() for v in train]) - centre
    height = (offsets @ up).mean()
    flat = offsets - (offsets @ up)[:, None] * up
    radius = flat.norm(dim=1).median()
    e1 = torch.nn.functional.normalize(flat[0], dim=0)
    e2 = torch.linalg.cross(up, e1)
    first = train[0]
    cams = []
    for k in range(frames):
        a = 2 * math.pi * k / frames
        eye = centre + height * up + radius * (math.cos(a) * e1 + math.sin(a) * e2)
        cams.append({"viewmat": look_at(eye, centre, up).float(), "K": first.K, "width": first.width,
                     "height": first.height, "name": f"orbit_{k:04d}"})
    return cams


def cameras(scene: Scene, spec: str, frames: int | None = None,
            corrections: dict[int, torch.Tensor] | None = None) -> list[dict]:
    """Cameras of ``--cameras spec``: "test", "train" (with the learnt ``corrections`` of
    :func:`scene_cameras`), "orbit" (``frames`` of them) or a JSON path."""
    if spec in ("test", "train"):
        return scene_cameras(scene, spec, corrections)
    if spec == "orbit":
        return orbit_cameras(scene, frames or ORBIT_FRAMES)
    return read_cameras_json(spec)
