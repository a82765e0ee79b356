"""Figures for docs/results.md: novel (test) views of trained runs beside their targets, and the
predicted sky cubemap of one test photo.

    python tools/figures.py OUT_PREFIX RUN_DIR [BASELINE_RUN_DIR] [--views N] [--scale K] [--device cuda:0]

Writes OUT_PREFIX-views.png (rows: photo | target | method | baseline, one per test view; images
enlarged K times, nearest neighbour) and OUT_PREFIX-sky.png (the first test view's cubemap, cross
layout).
"""

from __future__ import annotations

import argparse

import torch

from warpsky.eval import target_image
from warpsky.png import contact_sheet, save_png
from warpsky.model import open_run
from warpsky.train.driver import write_sky_png


@torch.no_grad()
def renders(run_dir: str, ids: list[int] | None = None, device: str = "cpu") -> tuple[list[int], list[torch.Tensor], object]:
    """(test view ids, renders [H,W,3] on the CPU, the opened run) of a run, appearance from each photo."""
    run = open_run(run_dir, device)
    ids = ids if ids is not None else run.scene.indices("test")
    out = []
    for i in ids:
        v = run.view(i)
        out.append(run.model.render(v, run.model.view_appearance(v, colour_match=True))["image"].clamp(0, 1).cpu())
    return ids, out, run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("prefix")
    ap.add_argument("run")
    ap.add_argument("baseline", nargs="?")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    args = ap.parse_args()
    ids, method, run = renders(args.run, device=args.device)
    ids, method = ids[: args.views], method[: args.views]
    base = renders(args.baseline, ids, args.device)[1] if args.baseline else None
    tiles = []
    for k, i in enumerate(ids):
        v = run.view(i)
        tiles += [v["image"].cpu(), target_image(v, run.scene.root, "auto")[0].cpu(), method[k]] + ([base[k]] if base else [])
    columns = 4 if base else 3
    sheet = contact_sheet(tiles, columns)
    big = sheet.repeat_interleave(args.scale, 0).repeat_interleave(args.scale, 1)
    save_png(f"{args.prefix}-views.png", big)
    app = run.model.view_appearance(run.view(ids[0]))
    if app is not None and app.sky_cubemap is not None:
        write_sky_png(f"{args.prefix}-sky.png", app.sky_cubemap[0].cpu())


if __name__ == "__main__":
    main()
