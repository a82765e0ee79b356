"""Evaluation of a trained run: PSNR, SSIM, LPIPS (:mod:`warpsky.metrics`), render speed.

Each test photo's appearance comes from its own photo through the encoders (the paper's
protocol), or, with ``half=True``, from the LEFT half of the photo only, the metrics then being
taken on the RIGHT half (NeRF-W's protocol: the appearance cannot copy the pixels it is scored on).
Under the half protocol the encoders' codes can also be fitted to the left half first
(:mod:`warpsky.appearance_fit`, as NeRF-W and WildGaussians evaluate).

Targets: the photo itself, or, for a generated scene, its clean truth ``truth/clean/NAME`` (same
appearance, transients removed); ``target="auto"`` takes the truth when the scene has it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Iterable
from pathlib import Path

import torch
from tqdm import tqdm

from warpsky.appearance_fit import AppearanceFit, fit_codes, require_codes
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


def check_protocol(half: bool, fit: AppearanceFit | None) -> None:
    """ValueError naming ``--fit-appearance`` when codes are to be fitted (``fit`` not None)
    under the full protocol, where they would be fitted to the very pixels that are scored."""
    if fit is not None and not half:
        raise ValueError("--fit-appearance needs --half: under the full protocol the appearance would be fitted to "
                         "the very pixels it is scored on")


@torch.no_grad()
def evaluate_views(model: SplatModel, views: Iterable[dict], scene_root: str | os.PathLike, half: bool = False,
                   target: str = "auto", lpips: Metric | None = None, colour_match: bool = True,
                   fit: AppearanceFit | None = None) -> list[dict]:
    """One row per view (:func:`warpsky.model.device_view`, on the model's device): ``name``,
    ``size`` (the view's width, height [px]), ``psnr`` [dB], ``ssim``, ``lpips`` (None without
    the metric), ``target``, ``render_seconds`` (rasterize + sky, the appearance given) and, for
    views with masks, ``regions``: PSNR per region and after the oracle colour fit
    (:func:`warpsky.diagnostics.error_split`, on the scored pixels). ``colour_match`` False leaves
    out the building colour match (ModelConfig.building_colour_match: the Gaussians' colour fitted
    to the photo's seen static pixels); the sky colour match is part of training and stays.
    ``fit`` (``half`` only, :func:`check_protocol`): the codes fitted to the left half first
    (:func:`warpsky.appearance_fit.fit_codes`; 0 steps: the encoders' codes through the same
    path), the building colour match then fitted under them; rows add ``fit_loss_before``,
    ``fit_loss_after`` (the left half's photometric loss at the encoders' and at the fitted
    codes) and ``fit_seconds`` [s]."""
    check_protocol(half, fit)
    rows = []
    for v in views:
        w = v["width"]
        seen = slice(0, w // 2) if half else slice(None)
        fitted = fit_codes(model, v, fit, seen) if fit is not None else None
        app = model.view_appearance(v, colour_match=colour_match, columns=seen,
                                    codes=fitted.codes if fitted is not None else None)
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
                     "render_seconds": seconds, **({"regions": error_split(pred, ref, masks)} if masks else {}),
                     **({"fit_loss_before": fitted.loss_before, "fit_loss_after": fitted.loss_after,
                         "fit_seconds": fitted.seconds} if fitted is not None else {})})
    return rows


def markdown_table(report: dict) -> str:
    """The per-photo rows and the mean of an eval report as a Markdown table."""
    fmt = lambda x, p: "n/a" if x is None else f"{x:.{p}f}"  # noqa: E731
    fit = report.get("fit_appearance")
    fitted = (f"appearance codes fitted to the left half ({fit['steps']} Adam steps at rate {fit['rate']:g}), "
              if fit else "")
    lines = [f"Run `{report['run']}`, step {report['step']}, {report['split']} split, {report['protocol']} protocol, "
             f"{fitted}target {report['target']}, images of {'x'.join(map(str, report['image_size']))} px (first photo), "
             f"building colour match {'on' if report.get('building_colour_match') else 'off'}, "
             f"{report['gaussians']} Gaussians, trained {report['train_seconds']:.0f} s, "
             f"render {report['render_fps']:.1f} FPS on {report['device']}.", "",
             "| photo | PSNR | SSIM | LPIPS |" + (" left-half loss, encoders | fitted |" if fit else ""),
             "|---|---|---|---|" + ("---|---|" if fit else "")]
    losses = lambda before, after: f" {before} | {after} |"  # noqa: E731
    for r in report["rows"]:
        lines.append(f"| {r['name']} | {fmt(r['psnr'], 2)} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} |"
                     + (losses(fmt(r["fit_loss_before"], 4), fmt(r["fit_loss_after"], 4)) if fit else ""))
    mean = lambda k: fmt(sum(r[k] for r in report["rows"]) / len(report["rows"]), 4)  # noqa: E731
    lines.append(f"| **mean** | **{fmt(report['psnr'], 2)}** | **{fmt(report['ssim'], 3)}** | **{fmt(report['lpips'], 3)}** |"
                 + (losses(f"**{mean('fit_loss_before')}**", f"**{mean('fit_loss_after')}**") if fit else ""))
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
                 max_side: int | None = None, fit_steps: int = 0, fit_rate: float = 0.01) -> dict:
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
    whichever protocol). ``fit_steps`` > 0 (``half`` only; 0: off): each photo's codes fitted to
    its left half first, by that many Adam steps at ``fit_rate`` on the run's photometric loss
    (:func:`evaluate_views`, :mod:`warpsky.appearance_fit`; a run without photo encoders is
    refused), written to ``eval*_half_fit{fit_steps}.json``, the report's ``fit_appearance``
    then being ``{"steps", "rate"}``."""
    if max_side is not None and max_side < 0:
        raise ValueError(f"--max-side must be >= 0 (0: full size), got {max_side}")
    settings = AppearanceFit(fit_steps, fit_rate)  # the flags, checked before the run is read
    check_protocol(half, settings if settings.steps else None)
    run = open_run(run_dir, device, max_side)
    ids = run.scene.indices(split)
    if not ids:
        raise ValueError(f"the scene of {run.root} has no {split} photos to evaluate")
    if max_side and all(max(image_size(run.scene.views[i].image_path)) <= max_side for i in ids):
        max_side = 0  # photos are never enlarged: that is their full size
    model = run.model
    fit = dataclasses.replace(settings, loss=run.cfg.loss) if settings.steps else None
    if fit is not None:
        require_codes(model)
    lpips, note = lpips_metric(model.device) if with_lpips else (None, "LPIPS not computed (--no-lpips)")
    evaluate_views(model, [run.view(ids[0])], run.scene.root, half, target, colour_match=colour_match)  # warm-up
    views = tqdm(map(run.view, ids), total=len(ids), desc=f"eval ({split})", unit="photo", disable=not progress)
    rows = evaluate_views(model, views, run.scene.root, half, target, lpips, colour_match, fit)
    report = {
        "run": str(run.root), "step": run.step, "split": split, "protocol": "nerfw-half" if half else "full",
        "target": rows[0]["target"], **summarize(rows), "lpips_note": note,
        "train_seconds": run.train_seconds, "render_fps": len(rows) / sum(r["render_seconds"] for r in rows),
        "gaussians": model.num_gaussians, "device": str(model.device), "max_side": max_side,
        "image_size": rows[0]["size"],
        "baseline": run.cfg.train.baseline, "building_colour_match": colour_match and model.models_appearance
        and model.networks.config.building_colour_match,
        **({"fit_appearance": {"steps": fit.steps, "rate": fit.rate}} if fit is not None else {}), "rows": rows,
    }
    stem = "eval" + ("_train" if split == "train" else "") + ("_half" if half else "")
    stem += ("" if fit is None else f"_fit{fit.steps}") + ("" if colour_match else "_no_colour_match")
    stem += "" if max_side is None else f"_at{max_side}" if max_side else "_full_size"
    for name, text in ((f"{stem}.json", json.dumps(report, indent=2) + "\n"), (f"{stem}.md", markdown_table(report))):
        with atomic_target(run.root / name) as tmp:
            Path(tmp).write_text(text)
    return report
