"""Evaluation of a trained run: PSNR, SSIM, LPIPS (when its weights are on disk), render speed.

Each test photo's appearance comes from its own photo through the encoders (the paper's
protocol), or, with ``half=True``, from the LEFT half of the photo only, the metrics then being
taken on the RIGHT half (NeRF-W's protocol: the appearance cannot copy the pixels it is scored on).

Targets: the photo itself, or, for a generated scene, its clean truth ``truth/clean/NAME`` (same
appearance, transients removed); ``target="auto"`` takes the truth when the scene has it.

Images are [H,W,3] in [0,1]. PSNR in dB over all pixels and channels; SSIM: kornia, 11-tap
Gaussian window (sigma 1.5), mean over the image; LPIPS: the ``lpips`` package (AlexNet), only
when the package and torchvision's AlexNet weights are already on disk (nothing is downloaded).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch
from kornia.metrics import ssim as _ssim_map

from warpsky.atomic import atomic_target
from warpsky.data.images import load_image
from warpsky.train.loop import Trainer, psnr

Metric = Callable[[torch.Tensor, torch.Tensor], float]


def ssim(pred: torch.Tensor, target: torch.Tensor) -> float:
    """Mean SSIM of two images [H,W,3] in [0,1] (kornia, 11-tap Gaussian window)."""
    to_bchw = lambda x: x.detach().permute(2, 0, 1)[None].float()  # noqa: E731
    return float(_ssim_map(to_bchw(pred), to_bchw(target), 11, max_val=1.0).mean())


def lpips_metric(device: torch.device) -> tuple[Metric | None, str]:
    """(LPIPS-AlexNet metric, "") when the ``lpips`` package and the AlexNet weights are on disk,
    else (None, why not). Never downloads."""
    try:
        import lpips
    except ImportError:
        return None, "LPIPS unavailable: the lpips package is not installed (pip install 'warpsky[lpips]')"
    weights = Path(torch.hub.get_dir()) / "checkpoints" / "alexnet-owt-7be5be79.pth"
    if not weights.is_file():
        return None, f"LPIPS unavailable: torchvision's AlexNet weights are not on disk ({weights})"
    net = lpips.LPIPS(net="alex", verbose=False).to(device).eval()
    to_nchw = lambda x: x.detach().permute(2, 0, 1)[None] * 2 - 1  # noqa: E731  lpips wants [-1, 1]

    def metric(pred: torch.Tensor, target: torch.Tensor) -> float:
        with torch.no_grad():
            return float(net(to_nchw(pred), to_nchw(target)))

    return metric, ""


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def target_image(trainer: Trainer, i: int, target: str) -> tuple[torch.Tensor, str]:
    """(image [H,W,3] that view ``i`` is scored against, its kind "photo" | "truth/clean")."""
    v = trainer.view(i)
    clean = Path(trainer.scene.root) / "truth" / "clean" / v["name"]
    if target == "clean" or (target == "auto" and clean.is_file()):
        return load_image(clean, (v["width"], v["height"])).to(trainer.device), "truth/clean"
    if target not in ("photo", "auto"):
        raise ValueError(f"target must be 'photo', 'clean' or 'auto', got {target!r}")
    return v["image"], "photo"


@torch.no_grad()
def evaluate_views(trainer: Trainer, indices: list[int], half: bool = False, target: str = "auto",
                   lpips: Metric | None = None) -> list[dict]:
    """One row per view: ``name``, ``psnr`` [dB], ``ssim``, ``lpips`` (None without the metric),
    ``target`` and ``render_seconds`` (rasterize + sky, the appearance given)."""
    rows = []
    for i in indices:
        v = trainer.view(i)
        w = v["width"]
        cols = slice(0, w // 2) if half else slice(None)
        app = None
        if trainer.model is not None:
            app = trainer.appearance(v["image"][:, cols], v["sky"][:, cols], v["static"][:, cols])
        _sync(trainer.device)
        t0 = time.perf_counter()
        pred = trainer.render(v, app)["image"].clamp(0, 1)
        _sync(trainer.device)
        seconds = time.perf_counter() - t0
        ref, kind = target_image(trainer, i, target)
        if half:
            pred, ref = pred[:, w // 2:], ref[:, w // 2:]
        rows.append({"name": v["name"], "psnr": psnr(pred, ref), "ssim": ssim(pred, ref),
                     "lpips": lpips(pred, ref) if lpips is not None else None, "target": kind,
                     "render_seconds": seconds})
    return rows


def summarize(rows: list[dict]) -> dict:
    """Means of ``psnr``, ``ssim`` and ``lpips`` (None when any row lacks it) over ``rows``."""
    mean = lambda k: sum(r[k] for r in rows) / len(rows) if rows and all(r[k] is not None for r in rows) else None  # noqa: E731
    return {"psnr": mean("psnr"), "ssim": mean("ssim"), "lpips": mean("lpips")}


def markdown_table(report: dict) -> str:
    """The per-photo rows and the mean of an eval report as a Markdown table."""
    fmt = lambda x, p: "n/a" if x is None else f"{x:.{p}f}"  # noqa: E731
    lines = [f"Run `{report['run']}`, step {report['step']}, {report['split']} split, {report['protocol']} protocol, "
             f"target {report['target']}, "
             f"{report['gaussians']} Gaussians, trained {report['train_seconds']:.0f} s, "
             f"render {report['render_fps']:.1f} FPS on {report['device']}.", "",
             "| photo | PSNR | SSIM | LPIPS |", "|---|---|---|---|"]
    for r in report["rows"]:
        lines.append(f"| {r['name']} | {fmt(r['psnr'], 2)} | {fmt(r['ssim'], 3)} | {fmt(r['lpips'], 3)} |")
    lines.append(f"| **mean** | **{fmt(report['psnr'], 2)}** | **{fmt(report['ssim'], 3)}** | **{fmt(report['lpips'], 3)}** |")
    if report["lpips_note"]:
        lines += ["", report["lpips_note"]]
    return "\n".join(lines) + "\n"


def evaluate_run(run_dir: str | os.PathLike, device: str = "cpu", half: bool = False, target: str = "auto",
                 with_lpips: bool = True, split: str = "test") -> dict:
    """Evaluate the last checkpoint of ``run_dir`` on its ``split`` ("test", or "train" to see how
    well the training photos are fitted); write ``eval.json`` (``eval_half.json`` for the NeRF-W
    protocol, ``eval_train*.json`` for the training split) and the Markdown table beside it;
    return the report."""
    from warpsky.train.driver import open_run

    run, trainer = open_run(run_dir, device)
    ids = trainer.scene.indices(split)
    if not ids:
        raise ValueError(f"the scene of {run.root} has no {split} photos to evaluate")
    lpips, note = lpips_metric(trainer.device) if with_lpips else (None, "LPIPS not computed (--no-lpips)")
    evaluate_views(trainer, ids[:1], half, target)  # warm-up: kernel compilation is not render time
    rows = evaluate_views(trainer, ids, half, target, lpips)
    report = {
        "run": str(run.root), "step": trainer.step, "split": split, "protocol": "nerfw-half" if half else "full",
        "target": rows[0]["target"], **summarize(rows), "lpips_note": note,
        "train_seconds": trainer.train_seconds, "render_fps": len(rows) / sum(r["render_seconds"] for r in rows),
        "gaussians": int(trainer.params["means"].shape[0]), "device": str(trainer.device),
        "baseline": trainer.cfg.train.baseline, "rows": rows,
    }
    stem = "eval" + ("_train" if split == "train" else "") + ("_half" if half else "")
    for name, text in ((f"{stem}.json", json.dumps(report, indent=2) + "\n"), (f"{stem}.md", markdown_table(report))):
        with atomic_target(run.root / name) as tmp:
            Path(tmp).write_text(text)
    return report
