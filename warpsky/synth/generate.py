"""Generate a small in-the-wild scene folder with known truth.

Layout of the output (the standard scene folder plus ``truth/``)::

    images/photo_NNN.png       the "tourist photos": own appearance, with transients
    masks/photo_NNN.png        true label maps (0 transient, 1 static, 2 sky), palette PNG
    sparse/0/                  COLMAP binary model (PINHOLE cameras, true poses, sparse points
                               sampled on the visible surfaces with reference colours and
                               multi-view tracks), written with pycolmap
    split.tsv                  NeRF-W split: every ``test_every``-th photo (sorted) is a test photo
    truth/clean/photo_NNN.png      own appearance, transients removed
    truth/reference/photo_NNN.png  the fixed REFERENCE appearance, transients removed
    truth/sky/photo_NNN.png        true sky mask of the clean view (255 = sky)
    truth/depth/photo_NNN.npy      float32 [H,W] z-depth of the static scene (inf = sky)
    truth/appearance.json          per-photo appearance and transients, the reference, and
                                   which training photo was shot with the reference appearance
    truth/README.md                this description
    contact_sheet.png              photo | true labels | clean | reference (up to 16 photos)

Pixel values are the mean of ``supersample``^2 rays per pixel (linear radiance, then the tone
curve); labels are the majority class of those rays.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..atomic import atomic_dir
from ..data.colmap import import_pycolmap
from ..data.prepare import CONTACT_SHEET_PHOTOS
from ..data.split import split_every_k, write_nerfw_tsv
from ..segment.classes import SKY, STATIC, TRANSIENT, save_label_map
from ..segment.contact import contact_sheet, overlay
from .appearance import REFERENCE, Appearance, camera_response, sample_appearance, sky_radiance
from .raycast import INF, cast
from .world import albedo, light_dir, sample_transients, static_shapes, transient_shapes


@dataclass
class SynthConfig:
    """Generator settings. ``size``: image width in px (height = 3/4 of it); ``test_every``: every
    k-th photo is a test photo (0: none); ``supersample``: rays per pixel along each axis;
    ``vary_appearance``: False shoots every photo with the reference appearance (one capture
    session); ``views``: "wide" (the building against the sky) or "close" (close-ups looking
    down at the walls and the ground: next to no sky in the photos).
    """

    photos: int = 40
    size: int = 160
    seed: int = 0
    test_every: int = 8
    supersample: int = 2
    points: int = 4000
    min_transients: int = 3
    max_transients: int = 6
    vary_appearance: bool = True
    views: str = "wide"

    def __post_init__(self):
        if self.views not in ("wide", "close"):
            raise ValueError(f"views must be 'wide' or 'close', got {self.views!r}")
        if self.photos < 2:
            raise ValueError(f"photos must be >= 2, got {self.photos}")
        if self.size < 8:
            raise ValueError(f"size must be >= 8 px, got {self.size}")
        if not 0 <= self.min_transients <= self.max_transients:
            raise ValueError(f"need 0 <= min_transients <= max_transients, got {self.min_transients}, {self.max_transients}")
        if self.test_every == 1 or self.test_every < 0:
            raise ValueError(f"test_every must be 0 (no test photos) or >= 2, got {self.test_every}")
        if self.supersample < 1:
            raise ValueError(f"supersample must be >= 1, got {self.supersample}")
        if self.points < 1:
            raise ValueError(f"points must be >= 1 (the sparse points that seed the Gaussians), got {self.points}")


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera 4x4 (OpenCV: x right, y down, z forward) for a camera at ``eye`` looking
    at ``target``, with world z up."""
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    down = np.cross(f, r)
    R = np.stack([r, down, f])
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = -R @ eye
    return M


def sample_cameras(cfg: SynthConfig, rng: np.random.Generator) -> list[dict]:
    """Cameras around the front of the building: name, viewmat [4,4], K [3,3], width, height."""
    w, h = cfg.size, max(1, round(cfg.size * 3 / 4))
    cams = []
    close = cfg.views == "close"
    for i in range(cfg.photos):
        az = math.radians(-160 + 140 * (i + rng.uniform(0.1, 0.9)) / cfg.photos)
        rad = rng.uniform(3.2, 4.0) if close else rng.uniform(6.0, 8.5)
        eye = np.array([rad * math.cos(az), rad * math.sin(az), rng.uniform(2.2, 2.6) if close else rng.uniform(0.4, 2.0)])
        target = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0.0, 0.3) if close else rng.uniform(1.0, 1.6)])
        hfov = math.radians(rng.uniform(50, 65))
        f = (w / 2) / math.tan(hfov / 2)
        K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
        cams.append(dict(name=f"photo_{i:03d}.png", viewmat=look_at(eye, target), K=K, width=w, height=h))
    return cams


def pixel_rays(cam: dict, ss: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """World rays of a camera, ``ss`` x ``ss`` per pixel: origins [N,3], unit directions [N,3],
    and the camera-frame z of each direction [N] (N = H*W*ss*ss, pixel-major)."""
    w, h, K = cam["width"], cam["height"], cam["K"]
    off = (torch.arange(ss, dtype=torch.float64) + 0.5) / ss
    u = (torch.arange(w, dtype=torch.float64)[:, None] + off[None]).reshape(-1)  # [W*ss]
    v = (torch.arange(h, dtype=torch.float64)[:, None] + off[None]).reshape(-1)  # [H*ss]
    vv, uu = torch.meshgrid(v, u, indexing="ij")  # [H*ss, W*ss]
    # reorder to [H, W, ss, ss] so that a pixel's rays are contiguous
    vv = vv.reshape(h, ss, w, ss).permute(0, 2, 1, 3).reshape(-1)
    uu = uu.reshape(h, ss, w, ss).permute(0, 2, 1, 3).reshape(-1)
    dc = torch.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], torch.ones_like(uu)], 1)
    R = torch.from_numpy(cam["viewmat"][:3, :3])
    eye = torch.from_numpy(-cam["viewmat"][:3, :3].T @ cam["viewmat"][:3, 3])
    norm = dc.norm(dim=1, keepdim=True)
    d = (dc / norm) @ R  # rows: R^T applied to each direction
    return eye.float().expand(d.shape[0], 3).contiguous(), d.float(), (1.0 / norm[:, 0]).float()


class _Surface:
    """Albedo, normal and shadowing of the nearest hits of a set of rays."""

    def __init__(self, shapes, colours, o, d, t, n, idx):
        self.hit = torch.isfinite(t)
        x = o + torch.where(self.hit, t, torch.zeros_like(t))[:, None] * d
        self.albedo = torch.zeros_like(o)
        for k, shape in enumerate(shapes):
            sel = idx == k
            if sel.any():
                self.albedo[sel] = colours[k].expand(int(sel.sum()), 3) if colours is not None else albedo(shape.material, x[sel], n[sel])
        L = light_dir()
        self.cos = (n @ L).clamp(min=0)
        lit = torch.zeros_like(t)
        front = self.hit & (self.cos > 0)
        if front.any():
            xs = x[front] + n[front] * 1e-3
            ts, _, _ = cast(static_shapes(), xs, L.expand(xs.shape[0], 3).contiguous())
            lit[front] = (~torch.isfinite(ts)).float()
        self.cos = self.cos * lit
        self.x = x

    def radiance(self, app: Appearance) -> torch.Tensor:
        sun, ambient = app.light()
        return self.albedo * (ambient + sun * self.cos[:, None])


def render_view(cam: dict, app: Appearance, occluders: list[dict], ss: int) -> dict:
    """Render one photo and its truth. Returns float32 [H,W,3] ``photo``, ``clean``,
    ``reference``; uint8 [H,W] ``labels`` (of the photo) and ``sky`` (bool, clean view);
    float32 [H,W] ``depth`` (z-depth, inf where sky covers most of the pixel)."""
    h, w = cam["height"], cam["width"]
    o, d, zdir = pixel_rays(cam, ss)
    statics = static_shapes()
    t_s, n_s, i_s = cast(statics, o, d)
    surf = _Surface(statics, None, o, d, t_s, n_s, i_s)
    t_t = torch.full_like(t_s, INF)
    if occluders:
        tshapes, tcols = transient_shapes(occluders)
        t_t, n_t, i_t = cast(tshapes, o, d)
        tsurf = _Surface(tshapes, tcols, o, d, t_t, n_t, i_t)
    occluded = t_t < t_s

    def compose(a: Appearance, with_transients: bool) -> torch.Tensor:
        rad = torch.where(surf.hit[:, None], surf.radiance(a), sky_radiance(a, d))
        if with_transients and occluders:
            rad = torch.where(occluded[:, None], tsurf.radiance(a), rad)
        rad = rad.reshape(h, w, ss * ss, 3).mean(2)  # the sensor integrates linear light
        return camera_response(a, rad)

    ray_label = torch.where(occluded, TRANSIENT, torch.where(surf.hit, STATIC, SKY))
    counts = torch.nn.functional.one_hot(ray_label.long(), 3).reshape(h, w, ss * ss, 3).sum(2)
    # ties: transient over static over sky (a pixel half covered by a person is not clean)
    labels = (counts * 4 - torch.arange(3)).argmax(-1).to(torch.uint8)
    sky_frac = (~surf.hit).float().reshape(h, w, ss * ss).mean(2)
    z = torch.where(surf.hit, t_s * zdir, torch.zeros_like(t_s)).reshape(h, w, ss * ss)
    nhit = surf.hit.float().reshape(h, w, ss * ss).sum(2)
    depth = torch.where(sky_frac > 0.5, torch.full_like(sky_frac, INF), z.sum(2) / nhit.clamp(min=1))
    return dict(
        photo=compose(app, True),
        clean=compose(app, False),
        reference=compose(REFERENCE, False),
        labels=labels,
        sky=sky_frac > 0.5,
        depth=depth,
    )


def sample_points(cams: list[dict], labels: list[np.ndarray], count: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the static surfaces seen by ``cams`` (random rays through random pixels, not
    through a pixel that the photo's transients hide: ``labels``, its label map [H,W]), with
    their colour in the REFERENCE appearance: xyz [M,3] float32, rgb [M,3] in [0,1], and the
    index into ``cams`` of the camera whose ray found each point [M]; M = count."""
    statics = static_shapes()
    xyz, rgb, src, found = [], [], [], 0
    for _ in range(20):  # rounds until enough rays hit a surface (the others see sky)
        if found >= count:
            break
        per = -(-2 * (count - found) // len(cams))
        for c, (cam, label) in enumerate(zip(cams, labels)):
            w, h, K = cam["width"], cam["height"], cam["K"]
            uv = rng.uniform([0, 0], [w, h], size=(per, 2))
            dc = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(per)], 1)
            dc /= np.linalg.norm(dc, axis=1, keepdims=True)
            R = cam["viewmat"][:3, :3]
            d = torch.from_numpy(dc @ R).float()
            o = torch.from_numpy(-R.T @ cam["viewmat"][:3, 3]).float().expand(per, 3).contiguous()
            t, n, i = cast(statics, o, d)
            surf = _Surface(statics, None, o, d, t, n, i)
            px = np.floor(uv).astype(int)
            seen = surf.hit & torch.from_numpy(label[px[:, 1], px[:, 0]] != TRANSIENT)
            xyz.append(surf.x[seen])
            rgb.append(camera_response(REFERENCE, surf.radiance(REFERENCE))[seen])
            src.append(torch.full((int(seen.sum()),), c))
            found += int(seen.sum())
    # a random subset, not the first ``count``: those would all come from the first cameras
    keep = torch.from_numpy(rng.permutation(found)[:count])
    return torch.cat(xyz)[keep].numpy(), torch.cat(rgb)[keep].numpy(), torch.cat(src)[keep].numpy()


def _observations(xyz: np.ndarray, src: np.ndarray, cams: list[dict], depths: list[np.ndarray],
                  labels: list[np.ndarray]) -> list[list[tuple[int, np.ndarray]]]:
    """For each camera, the (point index, pixel uv) of the points it sees: those within 1 % of
    its depth map of the static scene, and always those its own rays found (``src`` = camera
    index per point); never one that a transient of the photo hides (label map [H,W]), as a real
    SfM would not detect it there."""
    out = []
    hom = np.concatenate([xyz, np.ones((len(xyz), 1))], 1)
    for c, (cam, depth, label) in enumerate(zip(cams, depths, labels)):
        pc = hom @ cam["viewmat"].T
        z = pc[:, 2]
        uv = (pc[:, :3] @ cam["K"].T)[:, :2] / np.maximum(z, 1e-9)[:, None]
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam["width"]) & (uv[:, 1] >= 0) & (uv[:, 1] < cam["height"])
        idx = np.nonzero(inside)[0]
        px = np.floor(uv[idx]).astype(int)
        dz = depth[px[:, 1], px[:, 0]]
        ok = (np.isfinite(dz) & (np.abs(dz - z[idx]) < 0.01 * z[idx])) | (src[idx] == c)
        ok &= label[px[:, 1], px[:, 0]] != TRANSIENT
        out.append([(int(j), uv[j]) for j in idx[ok]])
    return out


def write_colmap(path: Path, cams: list[dict], xyz: np.ndarray, rgb: np.ndarray, src: np.ndarray, depths: list[np.ndarray],
                 labels: list[np.ndarray]) -> None:
    """Write a COLMAP binary model: one PINHOLE camera per photo, true poses, points + tracks
    (``src``: index into ``cams`` of the camera that found each point; ``depths`` and ``labels``
    [H,W] per photo: the static scene's z-depth and the true label map, for :func:`_observations`)."""
    pycolmap = import_pycolmap()

    rec = pycolmap.Reconstruction()
    obs = _observations(xyz, src, cams, depths, labels)
    tracks = [pycolmap.Track() for _ in range(len(xyz))]
    for k, (cam, seen) in enumerate(zip(cams, obs), start=1):
        K = cam["K"]
        c = pycolmap.Camera.create_from_model_name(k, "PINHOLE", float(K[0, 0]), cam["width"], cam["height"])
        c.params = [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
        rec.add_camera_with_trivial_rig(c)
        kps = np.array([uv for _, uv in seen], dtype=np.float64).reshape(-1, 2)
        image = pycolmap.Image(name=cam["name"], keypoints=kps, camera_id=k, image_id=k)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(cam["viewmat"][:3, :4]))
        for p2d, (j, _) in enumerate(seen):
            tracks[j].add_element(k, p2d)
    colours = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
    for j in range(len(xyz)):
        rec.add_point3D(xyz[j].astype(np.float64), tracks[j], colours[j])
    path.mkdir(parents=True, exist_ok=True)
    rec.write(path)


def generate(out_dir: str | os.PathLike, cfg: SynthConfig = SynthConfig(), overwrite: bool = False) -> Path:
    """Generate the scene folder ``out_dir`` (see the module docstring); returns its path.

    Runs torch single-threaded: the per-photo tensors are small, and on a busy CPU OpenMP's
    waiting threads made 12 photos take 48 s instead of 3.6 s (measured on 2 shared cores).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _generate(Path(out_dir), cfg, overwrite)
    finally:
        torch.set_num_threads(threads)


def _u8(image: torch.Tensor) -> np.ndarray:
    return (image.numpy() * 255 + 0.5).astype(np.uint8)


def _generate(out_dir: Path, cfg: SynthConfig, overwrite: bool) -> Path:
    from ..atomic import write_text
    from ..png import save_png

    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir} exists and is not empty; pass --force (overwrite=True) to replace it")
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    cams = sample_cameras(cfg, rng)
    split = split_every_k([c["name"] for c in cams], cfg.test_every) if cfg.test_every else {c["name"]: "train" for c in cams}
    reference_photo = next(n for n, s in split.items() if s == "train")
    meta = {"generator": asdict(cfg), "reference": REFERENCE.to_dict(), "reference_photo": reference_photo,
            "light_dir": light_dir().tolist(), "photos": {}}
    rows, captions, depths, labels = [], [], [], []
    sheet_every = max(1, -(-cfg.photos // CONTACT_SHEET_PHOTOS))
    with atomic_dir(out_dir) as tmp:
        for k, cam in enumerate(tqdm(cams, desc="rendering photos", unit="photo")):
            varied = cfg.vary_appearance and cam["name"] != reference_photo
            app = sample_appearance(rng) if varied else REFERENCE
            n_occ = int(rng.integers(cfg.min_transients, cfg.max_transients + 1))
            occ = sample_transients(rng, cam["viewmat"], cam["K"], cam["width"], cam["height"], n_occ)
            out = render_view(cam, app, occ, cfg.supersample)
            name = cam["name"]
            save_png(tmp / "images" / name, out["photo"].numpy())
            save_label_map(tmp / "masks" / name, out["labels"].numpy())
            save_png(tmp / "truth" / "clean" / name, out["clean"].numpy())
            save_png(tmp / "truth" / "reference" / name, out["reference"].numpy())
            save_png(tmp / "truth" / "sky" / name, out["sky"].numpy().astype(np.uint8) * 255)
            (tmp / "truth" / "depth").mkdir(parents=True, exist_ok=True)
            np.save(tmp / "truth" / "depth" / f"{Path(name).stem}.npy", out["depth"].numpy().astype(np.float32))
            depths.append(out["depth"].numpy())
            labels.append(out["labels"].numpy())
            meta["photos"][name] = {
                "split": split[name],
                "appearance": app.to_dict(),
                "transients": occ,
                "viewmat": cam["viewmat"].tolist(),
                "K": cam["K"].tolist(),
                "transient_fraction": float((out["labels"] == TRANSIENT).float().mean()),
                "sky_fraction": float((out["labels"] == SKY).float().mean()),
            }
            if k % sheet_every == 0:
                photo = _u8(out["photo"])
                rows.append([photo, overlay(photo, out["labels"].numpy()), _u8(out["clean"]), _u8(out["reference"])])
                captions.append(f"{name} ({split[name]})")
        train = [i for i, c in enumerate(cams) if split[c["name"]] == "train"]
        xyz, rgb, src = sample_points([cams[i] for i in train], [labels[i] for i in train], cfg.points, rng)
        write_colmap(tmp / "sparse" / "0", cams, xyz, rgb, np.asarray(train)[src], depths, labels)
        write_nerfw_tsv(tmp / "split.tsv", split, dataset="warpsky-synth")
        write_text(tmp / "truth" / "appearance.json", json.dumps(meta, indent=1))
        write_text(tmp / "truth" / "README.md", f"# A generated in-the-wild scene (warpsky generate)\n\n{__doc__}")
        contact_sheet(rows, captions, ["photo", "true labels", "clean", "reference"], tmp / "contact_sheet.png",
                      thumb_height=min(96, cams[0]["height"]), columns_of_rows=2,
                      footer="true labels: sky blue, static grey, transient red")
    return out_dir
