"""Evaluation of a trained run: PSNR, SSIM, LPIPS (:mod:`warpsky.metrics`), render speed.

Each test photo's appearance comes from its own photo through the encoders (the paper's
protocol), or, with ``half=True``, from the LEFT half of the photo only, the metrics then being
taken on the RIGHT half (NeRF-W's protocol: the appearance cannot copy the pixels it is scored on).

Targets: the photo itself, or, for a generated scene, its clean truth ``truth/clean/NAME`` (same
appearance, transients removed); ``target="auto"`` takes the truth when the scene has it.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable
from pathlib import Path

import torch
from tqdm import tqdm

from warpsky.atomic import atomic_target
from warpsky.data.images import image_size, load_image
from warpsky.diagnostics import REGIONS, error_split
from warpsky.metrics import Metric, lpips_metric, psnr, ssim, summarize
from warpsky.model import SplatModel, open_run


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def target_image(view: dict, scene_root: str | os.PathLike, target: str) -> tuple[torch.Tensor, str]:
    """(image [H,W,3] that ``view`` is scored against, on the view's device; its kind "photo" |
    "truth/clean"), the clean truth being ``scene_root/truth/clean/NAME``."""
    clean = Path(scene_root) / "truth" / "clean" / view["name"]
    if target == "clean" or (target == "auto" and clean.is_file()):
        return load_image(clean, (view["width"], view["height"])).to(view["image"].device), "truth/clean"
    if target not in ("photo", "auto"):
        raise ValueError(f"target must be 'photo', 'clean' or 'auto', got {target!r}")
    return view["image"], "photo"


@torch.no_grad()
def evaluate_views(model: SplatModel, views: Iterable[dict], scene_root: str | os.PathLike, half: bool = False,
                   target: str = "auto", lpips: Metric | None = None, colour_match: bool = True) -> list[dict]:
    """One row per view (:func:`warpsky.model.device_view`, on the model's device): ``name``,
    ``size`` (the view's width, height [px]), ``psnr`` [dB], ``ssim``, ``lpips`` (None without
    the metric), ``target``, ``render_seconds`` (rasterize + sky, the appearance given) and, for
    views with masks, ``regions``: PSNR per region and after the oracle colour fit
    (:func:`warpsky.diagnostics.error_split`, on the scored pixels). ``colour_match`` False leaves
    out the building colour match (ModelConfig.building_colour_match: the Gaussians' colour fitted
    to the photo's seen static pixels); the sky colour match is part of training and stays."""
    rows = []
    for v in views:
        w = v["width"]
        app = model.view_appearance(v, colour_match=colour_match, columns=slice(0, w // 2) if half else slice(None))
        _sync(model.device)
        t0 = time.perf_counter()
        pred = model.render(v, app)["image"].clamp(0, 1)
        _sync(model.device)
        seconds = time.perf_counter() - t0
        ref, kind = target_image(v, scene_root, target)
        scored = slice(w // 2, None) if half else slice(None)
        pred, ref = pred[:, scored], ref[:, scored]
        masks = {k: v[k][:, scored] for k in REGIONS if k in v}
        rows.append({"name": v["name"], "size": [w, v["height"]], "psnr": psnr(pred, ref), "ssim": ssim(pred, ref),
                     "lpips": lpips(pred, ref) if lpips is not None else None, "target": kind,
                     "render_seconds": seconds, **({"regions": error_split(pred, ref, masks)} if masks else {})})
    return rows


def markdown_table(report: dict) -> str:
    """The per-photo rows and the mean of an eval report as a Markdown table."""
    fmt = lambda x, p: "n/a" if x is None else f"{x:.{p}f}"  # noqa: E731
    lines = [f"Run `{report['run']}`, step {report['step']}, {report['split']} split, {report['protocol']} protocol, "
             f"target {report['target']}, images of {'x'.join(map(str, report['image_size']))} px (first photo), "
             f"building colour match {'on' if report.get('building_colour_match') else 'off'}, "
             f"{report['gaussians']} Gaussians, trained {report['train_seconds']:.0f} s, "
             f"render {report['render_fps']:.1f} FPS on {report['device']}.", "",
             "| photo | PSNR | SSIM | LPIPS |", "|---|---|---|---|"]
    for r in report["rows"]:
        lines.append(f"| {r['name']} | {fmt(r['psnr'], 2)} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} |")
    lines.append(f"| **mean** | **{fmt(report['psnr'], 2)}** | **{fmt(report['ssim'], 3)}** | **{fmt(report['lpips'], 3)}** |")
    if report["lpips_note"]:
        lines += ["", report["lpips_note"]]
    if report.get("regions"):
        lines += ["", region_table(report)]
    return "\n".join(lines) + "\n"


#: columns of the region table: key of warpsky.diagnostics.error_split, heading.
REGION_COLUMNS = (("all", "all"), ("sky", "sky"), ("static", "static"), ("transient", "transient"),
                  ("oracle_static", "static, colour oracle"), ("appearance_db", "oracle gain"))


def region_table(report: dict) -> str:
    """PSNR [dB] per region of each row and their mean, with the static pixels' PSNR after the
    oracle colour fit and its gain (module doc of warpsky.diagnostics), as Markdown."""
    fmt = lambda x: "-" if x is None or x != x else f"{x:.2f}"  # noqa: E731  (NaN: empty region)
    lines = ["PSNR by region (the colour oracle fits a per-channel gain and offset to the photo on the "
             "static pixels: a diagnosis, not a score):", "",
             "| photo | " + " | ".join(h for _, h in REGION_COLUMNS) + " |", "|---|" + "---|" * len(REGION_COLUMNS)]
    for r in report["rows"]:
        lines.append(f"| {r['name']} | " + " | ".join(fmt(r["regions"].get(k)) for k, _ in REGION_COLUMNS) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{fmt(report['regions'].get(k))}**" for k, _ in REGION_COLUMNS) + " |")
    return "\n".join(lines)


def evaluate_run(run_dir: str | os.PathLike, device: str = "cpu", half: bool = False, target: str = "auto",
                 with_lpips: bool = True, split: str = "test", progress: bool = False, colour_match: bool = True,
                 max_side: int | None = None) -> dict:
    """Evaluate the last checkpoint of ``run_dir`` on its ``split`` ("test", or "train" to see how
    well the training photos are fitted); write ``eval.json`` (``eval_half.json`` for the NeRF-W
    protocol, ``eval_train*.json`` for the training split) and the Markdown table beside it;
    return the report. ``progress``: a progress bar over the photos (on stderr). ``colour_match``
    False: without the building colour match (:func:`evaluate_views`), written to
    ``eval*_no_colour_match.json`` so that the main report stays. ``max_side`` [px]: render and
    score at photos of that longer side instead of the training size (0: full size;
    :func:`warpsky.model.open_run`), written to ``eval*_at{max_side}.json`` (``eval*_full_size.json``,
    also for a ``max_side`` no photo exceeds, since none is enlarged: the report's ``max_side`` is
    then 0); the report's ``image_size`` is (width, height) of the first photo (the whole photo,
    whichever protocol)."""
    if max_side is not None and max_side < 0:
        raise ValueError(f"--max-side must be >= 0 (0: full size), got {max_side}")
    run = open_run(run_dir, device, max_side)
    ids = run.scene.indices(split)
    if not ids:
        raise ValueError(f"the scene of {run.root} has no {split} photos to evaluate")
    if max_side and all(max(image_size(run.scene.views[i].image_path)) <= max_side for i in ids):
        max_side = 0  # photos are never enlarged: that is their full size
    model = run.model
    lpips, note = lpips_metric(model.device) if with_lpips else (None, "LPIPS not computed (--no-lpips)")
    evaluate_views(model, [run.view(ids[0])], run.scene.root, half, target, colour_match=colour_match)  # warm-up
    views = tqdm(map(run.view, ids), total=len(ids), desc=f"eval ({split})", unit="photo", disable=not progress)
    rows = evaluate_views(model, views, run.scene.root, half, target, lpips, colour_match)
    report = {
        "run": str(run.root), "step": run.step, "split": split, "protocol": "nerfw-half" if half else "full",
        "target": rows[0]["target"], **summarize(rows), "lpips_note": note,
        "train_seconds": run.train_seconds, "render_fps": len(rows) / sum(r["render_seconds"] for r in rows),
        "gaussians": model.num_gaussians, "device": str(model.device), "max_side": max_side,
        "image_size": rows[0]["size"],
        "baseline": run.cfg.train.baseline, "building_colour_match": colour_match and model.models_appearance
        and model.networks.config.building_colour_match, "rows": rows,
    }
    stem = "eval" + ("_train" if split == "train" else "") + ("_half" if half else "") + ("" if colour_match else "_no_colour_match")
    stem += "" if max_side is None else f"_at{max_side}" if max_side else "_full_size"
    for name, text in ((f"{stem}.json", json.dumps(report, indent=2) + "\n"), (f"{stem}.md", markdown_table(report))):
        with atomic_target(run.root / name) as tmp:
            Path(tmp).write_text(text)
    return report
