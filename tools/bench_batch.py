"""Several photos a step on one device: it/s, photos/s and held-out PSNR at batch sizes B (issue 16).

    python tools/bench_batch.py SCENE --device cuda --max-side 626 --preset quality --batches 1 2 4
    python tools/bench_batch.py SCENE --device cpu --max-side 32 --preset fast --photos 40 --batches 1 2 --no-append

Each run trains the preset (as is, no fitting to the scene) at batch size B with every step count
divided by B (iterations, refine start / stop / interval, opacity reset, SH interval: gsplat's
``steps_scaler``), so every run sees the same number of photos (``--photos``, default the
preset's iterations); the learning rates follow the batch rule (docs/training.md). Then the test
views are scored (the paper's protocol, warpsky.eval). The table is appended to docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_raster import machine_line  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def batch_config(cfg, batch: int, photos: int):
    """``cfg`` at ``batch`` photos a step, its step counts scaled to ``photos`` photos in all
    (``warpsky.config.with_iterations`` to ``photos / batch`` steps)."""
    from warpsky.config import with_iterations

    return with_iterations(cfg, max(1, round(photos / batch))).replace(
        batch_size=batch, log_every=0, eval_every=0, preview_every=0, checkpoint_every=0)


def run(scene: Path, cfg, device: str) -> dict:
    from warpsky.eval import evaluate_views
    from warpsky.metrics import summarize
    from warpsky.train.driver import train

    with tempfile.TemporaryDirectory() as tmp:
        trainer, _ = train(scene, Path(tmp) / "run", cfg, preset="bench", device=device)
        ids = trainer.scene.indices("test")
        score = summarize(evaluate_views(trainer.model, map(trainer.view, ids), trainer.scene.root))
    steps = trainer.step
    return {"batch": cfg.train.batch_size, "steps": steps, "seconds": trainer.train_seconds,
            "it_s": steps / trainer.train_seconds, "photos_s": steps * cfg.train.batch_size / trainer.train_seconds,
            "psnr": score["psnr"], "gaussians": trainer.model.num_gaussians}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", type=Path, help="a prepared scene folder (warpsky prepare / warpsky synth)")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--preset", default="quality")
    ap.add_argument("--max-side", type=int, default=626, help="long side of the training photos [px]")
    ap.add_argument("--photos", type=int, help="photos seen by each run (default: the preset's iterations)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--no-append", action="store_true", help="print only")
    args = ap.parse_args()
    from warpsky.config import preset

    base = preset(args.preset).replace(max_side=args.max_side, seed=args.seed)
    photos = args.photos or base.train.iterations
    rows = [run(args.scene, batch_config(base, b, photos), args.device) for b in args.batches]
    lines = [f"\n### Photos per step ({args.scene.name}, {args.preset} preset, {args.max_side} px, {photos} photos "
             "per run, step counts / B)\n", machine_line(torch.device(args.device)) + "\n",
             "| batch B | steps | train s | it/s | photos/s | held-out PSNR (dB) | Gaussians |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['batch']} | {r['steps']} | {r['seconds']:.1f} | {r['it_s']:.2f} | {r['photos_s']:.2f} | "
              f"{r['psnr']:.2f} | {r['gaussians']} |" for r in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_append:
        with open(args.output, "a") as f:
            f.write(text)


if __name__ == "__main__":
    main()
