"""Turn a photo folder (posed or not) into a scene folder with pseudo masks and a split.

Input: a folder with a COLMAP model (``sparse/0/`` or ``sparse/``, photos in ``images/``) or a
folder of unposed photos (or one whose ``images/`` holds them), which is posed by
:func:`warpsky.data.sfm.run_sfm`. The input folder is never written to.

Output (see :mod:`warpsky.data.scene`): ``images/`` (links to the input photos, or undistorted
copies when the camera has distortion), ``masks/``, ``sparse/0/`` (PINHOLE), ``split.tsv``,
``contact_sheet.png`` and ``prepare.json`` (what was done, pixel shares per class).

Photos that cannot be read (:func:`warpsky.data.images.check_photo`: not an image, a truncated
file) are left out of the scene: not posed, or taken out of the input's COLMAP model; the
summary's ``left_out`` names each with the reason.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from . import colmap
from ..atomic import atomic_dir, write_text
from .scene import mask_name
from .split import check_split, read_nerfw_tsv, split_every_k, split_from_list, write_nerfw_tsv

#: at most this many photos go on the contact sheet (evenly spaced over the scene).
CONTACT_SHEET_PHOTOS = 16


def find_model(folder: Path) -> Path | None:
    """The COLMAP model folder inside ``folder`` (``sparse/0`` or ``sparse``), if any."""
    for cand in (folder / "sparse" / "0", folder / "sparse"):
        if cand.is_dir() and any(cand.glob("cameras.*")):
            return cand
    return None


def photo_folder(input_dir: Path) -> Path:
    """Where the photos of an input folder lie: its ``images/`` when it has one, else itself."""
    return input_dir / "images" if (input_dir / "images").is_dir() else input_dir


def check_folders(input_dir: str | os.PathLike, out_dir: str | os.PathLike, overwrite: bool = False) -> tuple[Path, Path]:
    """(input folder, scene folder), resolved, once it is clear that the scene can be written:
    the input folder exists and holds photos (SfMError naming it when it holds none), the scene
    folder lies outside it and is empty unless ``overwrite``."""
    from .sfm import list_photos

    input_dir, out_dir = Path(input_dir).resolve(), Path(out_dir).resolve()
    if not input_dir.is_dir():
        raise FileNotFoundError(f"input folder {input_dir} does not exist")
    list_photos(photo_folder(input_dir))
    if out_dir == input_dir or input_dir in out_dir.parents:
        raise ValueError(f"the scene folder {out_dir} must lie outside the input folder {input_dir}")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir} exists and is not empty; pass --force to replace it")
    return input_dir, out_dir


def unreadable_photos(image_dir: Path, names: list[str]) -> dict[str, str]:
    """{name: why} for the photos ``names`` under ``image_dir`` that cannot be read."""
    from .images import check_photo

    bad = {}
    for name in names:
        try:
            check_photo(image_dir / name)
        except ValueError as exc:
            bad[name] = str(exc)
    return bad


def prepare_scene(
    input_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    backend,
    split: str | os.PathLike | int | list[str] = 8,
    overwrite: bool = False,
    sfm_options: dict | None = None,
    segmentation: dict | None = None,
    track_check: bool = False,
) -> dict:
    """Write the scene folder ``out_dir`` from ``input_dir``; returns the summary dict.

    ``backend``: a pseudo-mask backend (see :func:`warpsky.segment.backends.make_backend`).
    ``split``: a NeRF-W tsv, k (every k-th photo is test) or a list of test names. A tsv is read,
    and a list checked against the input's photos, before any photo is posed, so that a bad split
    fails before SfM; test photos that SfM does not register are left out of the split and named
    in the summary's ``unregistered_test``.
    ``segmentation``: how ``backend`` was made (``{"backend", "model", "classes"}``, as for
    :func:`warpsky.segment.backends.make_backend`), recorded in prepare.json so that
    ``warpsky render`` can segment a new photo the same way.
    ``track_check``: relabel transient regions that hold SfM-tracked keypoints as static
    (:mod:`warpsky.segment.tracks`; off by default, docs/data.md says why).
    """
    from .sfm import SfMError, list_photos, run_sfm

    input_dir, out_dir = check_folders(input_dir, out_dir, overwrite)
    split_tsv = read_nerfw_tsv(split) if isinstance(split, (str, os.PathLike)) else None
    if not isinstance(split, (int, str, os.PathLike)):
        split = list(split)
        split_from_list(list_photos(photo_folder(input_dir)), split, str(photo_folder(input_dir)))  # before SfM
    summary: dict = {"input": str(input_dir), **({"segmentation": segmentation} if segmentation else {})}
    with atomic_dir(out_dir) as tmp:
        model_dir = find_model(input_dir)
        image_dir = photo_folder(input_dir)
        if model_dir is None:
            names = list_photos(image_dir)
            summary["left_out"] = unreadable_photos(image_dir, names)
            readable = [n for n in names if n not in summary["left_out"]]
            if not readable:
                raise SfMError(f"none of the {len(names)} photos in {image_dir} can be read: "
                               f"{'; '.join(summary['left_out'].values())}")
            rec = run_sfm(image_dir, tmp / ".sfm", names=readable, **(sfm_options or {}))
            model_dir = tmp / ".sfm" / "largest"
            model_dir.mkdir()
            rec.write(model_dir)
            summary.update(posed_by="pycolmap", photos=len(names), registered=rec.num_reg_images())
        else:
            rec = colmap.read_model(model_dir)
            posed = {im.name: im for im in rec.images.values() if im.has_pose and (image_dir / im.name).is_file()}
            summary["left_out"] = unreadable_photos(image_dir, sorted(posed))
            for name in summary["left_out"]:  # out of the model the scene gets (and undistortion reads)
                rec.deregister_frame(posed[name].frame_id)
            summary.update(posed_by=f"input model {model_dir}", photos=len(list_photos(image_dir)),
                           registered=rec.num_reg_images())
            if summary["left_out"]:
                model_dir = tmp / ".readable"
                model_dir.mkdir()
                rec.write(model_dir)
        if colmap.is_distorted(rec):
            colmap.undistort(model_dir, image_dir, tmp / ".undistorted")
            shutil.move(str(tmp / ".undistorted" / "images"), str(tmp / "images"))
            shutil.move(str(tmp / ".undistorted" / "sparse"), str(tmp / "sparse"))
            shutil.rmtree(tmp / ".undistorted")
            summary["undistorted"] = True
        else:
            (tmp / "sparse" / "0").mkdir(parents=True)
            rec.write(tmp / "sparse" / "0")
            for im in rec.images.values():
                if not im.has_pose:
                    continue
                src = image_dir / im.name
                if not src.is_file():
                    raise FileNotFoundError(f"photo {src} of the model in {model_dir} is missing")
                dst = tmp / "images" / im.name
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.symlink(src, dst)
            summary["undistorted"] = False
        for work in (".sfm", ".readable"):
            if (tmp / work).exists():
                shutil.rmtree(tmp / work)

        rec = colmap.read_model(tmp / "sparse" / "0")
        names = sorted(im.name for im in rec.images.values() if im.has_pose)
        if isinstance(split, int):
            split_map = split_every_k(names, split)
        elif split_tsv is not None:
            split_map = check_split(split_tsv, names, str(split))
        else:
            summary["unregistered_test"] = sorted(set(split) - set(names))
            split_map = split_from_list(names, set(split) & set(names))
        write_nerfw_tsv(tmp / "split.tsv", {n: split_map[n] for n in names}, dataset=input_dir.name)

        tracks = {im.name: colmap.tracked_keypoints(im) for im in rec.images.values() if im.has_pose} if track_check else None
        summary.update(segment_photos(tmp, names, backend, tracks))
        summary["test"] = sum(split_map[n] == "test" for n in names)
        write_text(tmp / "prepare.json", json.dumps(summary, indent=1))
    return summary


def segment_photos(scene_dir: Path, names: list[str], backend, tracks: dict[str, np.ndarray] | None = None) -> dict:
    """Run ``backend`` on each photo of ``scene_dir/images``, then the track check with each
    photo's tracked keypoints [K,2] (``tracks``, by name; None: no check), write ``masks/`` and
    the contact sheet; returns the share of pixels per class over all photos and per photo, and
    with the check its ``track_check`` summary (regions and share of pixels made static)."""
    from ..segment.classes import CLASS_NAMES, save_label_map
    from ..segment.contact import contact_sheet, overlay
    from ..segment.tracks import static_by_tracks

    totals = np.zeros(3)
    per_photo, checked = {}, {}
    sheet_every = max(1, -(-len(names) // CONTACT_SHEET_PHOTOS))
    rows, captions = [], []
    for k, name in enumerate(tqdm(names, desc="pseudo masks", unit="photo")):
        with Image.open(scene_dir / "images" / name) as im:
            photo = np.asarray(im.convert("RGB"))
        labels = backend(photo, name)
        if labels.shape != photo.shape[:2]:
            raise ValueError(f"the backend gave a {labels.shape} label map for {name}, which is {photo.shape[:2]}")
        segmented = labels
        if tracks is not None:
            labels, checked[name] = static_by_tracks(labels, tracks[name])
        save_label_map(scene_dir / "masks" / mask_name(name), labels)
        counts = np.bincount(labels.reshape(-1), minlength=3)[:3]
        totals += counts
        per_photo[name] = {c: float(v) for c, v in zip(CLASS_NAMES, counts / labels.size)}
        if k % sheet_every == 0:
            thumb = np.asarray(Image.fromarray(photo).resize((max(1, photo.shape[1] * 160 // photo.shape[0]), 160), Image.Resampling.BOX))
            shown = (segmented, labels) if tracks is not None else (labels,)
            small = lambda m: np.asarray(Image.fromarray(m).resize(thumb.shape[1::-1], Image.Resampling.NEAREST))  # noqa: E731
            rows.append([thumb] + [overlay(thumb, small(m)) for m in shown])
            captions.append(name)
    headings = ["photo", "segmenter", "after the track check"] if tracks is not None else ["photo", "pseudo masks"]
    contact_sheet(rows, captions, headings, scene_dir / "contact_sheet.png", thumb_height=160,
                  columns_of_rows=4, footer="pseudo masks: sky blue, static grey, transient red")
    summary = {"pixel_share": {c: float(v) for c, v in zip(CLASS_NAMES, totals / totals.sum())}, "per_photo": per_photo}
    if tracks is not None:
        summary["track_check"] = {"regions": sum(c["regions"] for c in checked.values()),
                                  "pixel_share": sum(c["pixels"] for c in checked.values()) / totals.sum(),
                                  "unchecked": sorted(n for n, c in checked.items() if not c["checked"]),
                                  "per_photo": checked}
    return summary
