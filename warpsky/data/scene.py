"""A scene folder as a dataset: posed pinhole views, lazy photos and masks, sparse points.

Scene folder layout (written by ``warpsky prepare`` and ``warpsky synth``)::

    images/        the photos (names as in the COLMAP model)
    masks/         one palette PNG label map per photo, ``<stem>.png``: 0 transient, 1 static, 2 sky
    sparse/0/      COLMAP model (binary or text)
    split.tsv      NeRF-W split (filename, id, split, dataset)

Per view: ``viewmat`` float32 [4,4] world-to-camera (OpenCV axes), ``K`` float32 [3,3] pinhole
intrinsics in pixels of the (downscaled) image, pixel centres at +0.5; images float32 [H,W,3]
in [0,1]; masks bool [H,W]. Sparse points ``points`` float32 [M,3] (world units) and ``colors``
float32 [M,3] in [0,1].
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from . import colmap
from .images import check_photo, image_size, load_image, load_image_uint8, load_label_map, scale_intrinsics, target_size
from .split import SplitError, check_split, read_nerfw_tsv, split_every_k, split_from_list

#: photo suffixes a scene's ``images/`` may hold.
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".JPG", ".JPEG", ".PNG")
#: when a scene has no split.tsv and none is given, every k-th photo is a test photo.
DEFAULT_TEST_EVERY = 8


class SceneError(ValueError):
    """A scene folder is incomplete or inconsistent (the message names the file at fault)."""


def mask_name(image_name: str) -> str:
    """Name of the label map of a photo inside ``masks/``: the photo's name with ``.png``."""
    return str(Path(image_name).with_suffix(".png"))


@dataclass(frozen=True)
class View:
    """One posed photo. ``width``/``height``/``K`` are those of the image as loaded (downscaled)."""

    index: int
    name: str
    image_path: Path
    mask_path: Path | None
    split: str
    width: int
    height: int
    viewmat: torch.Tensor  # float32 [4,4] world-to-camera, OpenCV axes
    K: torch.Tensor  # float32 [3,3] pixels

    @property
    def camera_center(self) -> torch.Tensor:
        """Camera centre in world coordinates, float32 [3]."""
        R, t = self.viewmat[:3, :3], self.viewmat[:3, 3]
        return -(R.T @ t)


class Scene(torch.utils.data.Dataset):
    """Posed photos of one place. Indexing returns a dict for one view:

    ``image`` float32 [H,W,3]; ``sky``, ``static``, ``transient`` bool [H,W] (absent when the
    scene has no masks); ``viewmat`` [4,4]; ``K`` [3,3]; ``width``, ``height``, ``name``,
    ``index``, ``split``. Nothing is read from disk before a view is asked for.
    """

    def __init__(self, root: Path, views: list[View], points: torch.Tensor, colors: torch.Tensor):
        self.root = root
        self.views = views
        self.points = points
        self.colors = colors

    @classmethod
    def load(
        cls,
        root: str | os.PathLike,
        downscale: float | None = None,
        max_side: int | None = None,
        split: str | os.PathLike | int | Sequence[str] | None = None,
        undistort_cache: str | os.PathLike | None = None,
    ) -> "Scene":
        """Open a scene folder.

        ``downscale``/``max_side``: see :func:`warpsky.data.images.target_size`.
        ``split``: a NeRF-W tsv path, an int k (every k-th photo is test), or a list of test
        photo names; by default ``root/split.tsv``, else every 8th photo.
        ``undistort_cache``: folder where distorted models are undistorted once; without it a
        distorted camera raises :class:`~warpsky.data.colmap.DistortedCameraError`.

        Every photo and label map is checked once (:func:`~warpsky.data.images.check_photo`:
        header, PNG checksums, JPEG end marker; no pixels decoded) and a scene with files that
        cannot be read is refused with all of them named at once.
        """
        root = Path(root)
        sparse = root / "sparse" / "0"
        if not sparse.is_dir() and (root / "sparse").is_dir():
            sparse = root / "sparse"
        image_dir = root / "images"
        if not image_dir.is_dir():
            raise SceneError(f"scene {root} has no images/ folder")
        rec = colmap.read_model(sparse)
        mask_dir = root / "masks"
        if colmap.is_distorted(rec):
            if undistort_cache is None:
                cam = next(c for c in rec.cameras.values() if colmap.is_distorted_camera(c))
                colmap.pinhole_K(cam)  # raises DistortedCameraError with the how-to
            if mask_dir.is_dir() and any(mask_dir.glob("*.png")):
                raise SceneError(
                    f"{mask_dir} holds label maps of distorted photos; run `warpsky prepare {root} -o NEW_DIR` "
                    "to get an undistorted scene with matching masks"
                )
            cache = colmap.undistort(sparse, image_dir, undistort_cache)
            rec = colmap.read_model(cache / "sparse" / "0")
            image_dir = cache / "images"

        images = sorted(rec.images.values(), key=lambda im: im.name)
        images = [im for im in images if im.has_pose]
        names = [im.name for im in images]
        split_map = _resolve_split(root, names, split)

        views, unreadable = [], []
        for i, im in enumerate(images):
            cam = rec.cameras[im.camera_id]
            path = image_dir / im.name
            mpath = mask_dir / mask_name(im.name)
            if not path.is_file():
                raise SceneError(f"photo {path} of the COLMAP model in {sparse} is missing")
            try:
                size = check_photo(path)
                if mpath.is_file():
                    check_photo(mpath)
            except ValueError as exc:
                unreadable.append(str(exc))
                continue
            if size != (cam.width, cam.height):
                raise SceneError(
                    f"photo {path} is {size[0]}x{size[1]} but its camera {im.camera_id} in {sparse} is "
                    f"{cam.width}x{cam.height}: the photos do not match the poses"
                )
            K, viewmat = colmap.pinhole_K(cam), colmap.viewmat(im)
            if not (np.isfinite(K).all() and np.isfinite(viewmat).all()):
                raise SceneError(f"photo {im.name} has a NaN or infinite pose or camera {im.camera_id} in {sparse}")
            out_size = target_size(cam.width, cam.height, downscale, max_side)
            K = scale_intrinsics(K, (cam.width, cam.height), out_size)
            views.append(
                View(
                    index=i,
                    name=im.name,
                    image_path=path,
                    mask_path=mpath if mpath.is_file() else None,
                    split=split_map[im.name],
                    width=out_size[0],
                    height=out_size[1],
                    viewmat=torch.from_numpy(viewmat.astype(np.float32)),
                    K=torch.from_numpy(K.astype(np.float32)),
                )
            )
        if unreadable:
            masks = f" --backend masks --model {mask_dir}" if mask_dir.is_dir() else ""
            raise SceneError(f"{len(unreadable)} file(s) of scene {root} cannot be read: {'; '.join(unreadable)}; "
                             f"`warpsky prepare {root} -o NEW_SCENE{masks}` makes a scene that leaves them out")
        xyz, rgb = colmap.sparse_points(rec)
        if bad := int((~np.isfinite(xyz).all(axis=1)).sum()):
            raise SceneError(f"{bad} of the {len(xyz)} sparse points in {sparse} have NaN or infinite positions")
        return cls(root, views, torch.from_numpy(xyz), torch.from_numpy(rgb))

    def __len__(self) -> int:
        return len(self.views)

    @property
    def has_masks(self) -> bool:
        """True when every view has a label map."""
        return all(v.mask_path is not None for v in self.views)

    def indices(self, split: str) -> list[int]:
        """Indices of the views in ``"train"`` or ``"test"``."""
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        return [v.index for v in self.views if v.split == split]

    def image(self, i: int) -> torch.Tensor:
        """Photo of view ``i``: float32 [H,W,3] in [0,1] at the view's (downscaled) size."""
        v = self.views[i]
        return load_image(v.image_path, (v.width, v.height))

    def image_uint8(self, i: int) -> np.ndarray:
        """Photo of view ``i`` as its uint8 [H,W,3] bytes (``image(i)`` is them over 255)."""
        v = self.views[i]
        return load_image_uint8(v.image_path, (v.width, v.height))

    def label_map(self, i: int) -> np.ndarray:
        """uint8 [H,W] label map (0 transient, 1 static, 2 sky) of view ``i``; SceneError naming
        the file for another size or another value."""
        from ..segment.classes import check_label_map

        v = self.views[i]
        if v.mask_path is None:
            raise SceneError(f"view {v.name} has no label map in {self.root / 'masks'}; run `warpsky prepare`")
        msize, psize = image_size(v.mask_path), image_size(v.image_path)
        if msize != psize:
            raise SceneError(f"label map {v.mask_path} is {msize[0]}x{msize[1]} but its photo is {psize[0]}x{psize[1]}")
        try:
            return check_label_map(load_label_map(v.mask_path, (v.width, v.height)))
        except ValueError as exc:
            raise SceneError(f"label map {v.mask_path}: {exc}") from None

    def __getitem__(self, i: int) -> dict:
        from ..segment.classes import split_masks

        v = self.views[i]
        item = {
            "index": v.index,
            "name": v.name,
            "split": v.split,
            "image": self.image(i),
            "viewmat": v.viewmat,
            "K": v.K,
            "width": v.width,
            "height": v.height,
        }
        if v.mask_path is not None:
            sky, static, transient = split_masks(self.label_map(i))
            item.update(sky=torch.from_numpy(sky), static=torch.from_numpy(static), transient=torch.from_numpy(transient))
        return item


def _resolve_split(root: Path, names: list[str], split) -> dict[str, str]:
    if split is None:
        tsv = root / "split.tsv"
        if tsv.is_file():
            return check_split(read_nerfw_tsv(tsv), names, str(tsv))
        return split_every_k(names, DEFAULT_TEST_EVERY)
    if isinstance(split, int):
        return split_every_k(names, split)
    if isinstance(split, (str, os.PathLike)):
        return check_split(read_nerfw_tsv(split), names, str(split))
    if isinstance(split, Sequence):
        return split_from_list(names, split)
    raise SplitError(f"split must be a tsv path, an int k or a list of test names, got {type(split).__name__}")
