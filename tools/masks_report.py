"""Measure pseudo masks against foreground masks (e.g. ../shared/data/statue-of-liberty).

Runs a backend on every photo of PHOTOS_DIR/images that has a mask in PHOTOS_DIR/masks (white =
foreground), on the original photos (the masks belong to them), and prints a Markdown report:
pixel shares per class, and how well (1 - sky) covers the foreground. Optionally writes a
contact sheet (photo | pseudo masks | foreground mask) of a few photos.

    python tools/masks_report.py ../shared/data/statue-of-liberty --model ../shared/models [--sheet docs/images/x.png]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from warpsky.segment.backends import make_backend
from warpsky.segment.classes import SKY, STATIC, TRANSIENT, ClassSets, classify
from warpsky.segment.contact import contact_sheet, overlay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--model", help="TFLite model file or folder")
    ap.add_argument("--sheet", help="write a contact sheet PNG here")
    ap.add_argument("--sheet-photos", type=int, default=8)
    args = ap.parse_args()
    root = Path(args.folder)
    backend = make_backend("deeplab-ade20k", ClassSets(), model=args.model)
    paper = ClassSets.preset("paper")
    names = sorted(p.name for p in (root / "masks").iterdir() if (root / "images" / p.name).is_file())
    tot = {"default": np.zeros(3), "paper": np.zeros(3)}
    inside = np.zeros(4)  # non-sky, static, transient, count (pixels inside the foreground)
    outside = np.zeros(2)  # sky, count (pixels outside)
    ious, recalls, rows, secs = [], [], [], []
    for k, name in enumerate(tqdm(names, desc="segmenting", unit="photo")):
        photo = np.asarray(Image.open(root / "images" / name).convert("RGB"))
        fg = np.asarray(Image.open(root / "masks" / name).convert("L").resize(photo.shape[1::-1], Image.Resampling.NEAREST)) > 127
        t0 = time.perf_counter()
        ids = backend.semantic(photo)
        secs.append(time.perf_counter() - t0)
        lab = classify(ids, backend.id2name, backend.classes)
        lab_paper = classify(ids, backend.id2name, paper)
        tot["default"] += np.bincount(lab.ravel(), minlength=3)[:3]
        tot["paper"] += np.bincount(lab_paper.ravel(), minlength=3)[:3]
        non_sky = lab != SKY
        inside += [(non_sky & fg).sum(), ((lab == STATIC) & fg).sum(), ((lab == TRANSIENT) & fg).sum(), fg.sum()]
        outside += [((lab == SKY) & ~fg).sum(), (~fg).sum()]
        ious.append((non_sky & fg).sum() / max(1, (non_sky | fg).sum()))
        recalls.append((non_sky & fg).sum() / max(1, fg.sum()))
        if args.sheet and k % max(1, len(names) // args.sheet_photos) == 0 and len(rows) < args.sheet_photos:
            h = 160
            w = photo.shape[1] * h // photo.shape[0]
            th = np.asarray(Image.fromarray(photo).resize((w, h), Image.Resampling.BOX))
            lt = np.asarray(Image.fromarray(lab).resize((w, h), Image.Resampling.NEAREST))
            ft = np.asarray(Image.fromarray(fg.astype(np.uint8) * 255).resize((w, h), Image.Resampling.NEAREST))
            rows.append((name, [th, overlay(th, lt), np.repeat(ft[..., None], 3, 2)]))
    print(f"photos: {len(names)}; segmentation {np.mean(secs):.2f} s/photo (median {np.median(secs):.2f})\n")
    print("| classes | sky | static | transient |\n| --- | --- | --- | --- |")
    for key, v in tot.items():
        s = v / v.sum()
        print(f"| {key} | {s[SKY]:.1%} | {s[STATIC]:.1%} | {s[TRANSIENT]:.1%} |")
    print()
    print(f"inside the foreground masks ({inside[3] / (inside[3] + outside[1]):.1%} of pixels): "
          f"not sky {inside[0] / inside[3]:.1%}, static {inside[1] / inside[3]:.1%}, transient {inside[2] / inside[3]:.1%}")
    print(f"outside them: sky {outside[0] / outside[1]:.1%}")
    print(f"per photo, share of the foreground labelled not-sky: mean {np.mean(recalls):.1%}, "
          f"min {np.min(recalls):.1%} ({names[int(np.argmin(recalls))]}), median {np.median(recalls):.1%}")
    print(f"per photo IoU of (1 - sky) with the foreground: mean {np.mean(ious):.3f}, median {np.median(ious):.3f}")
    if args.sheet:
        contact_sheet([r for _, r in rows], [n for n, _ in rows], ["photo", "pseudo masks", "foreground mask"],
                      args.sheet, thumb_height=160, columns_of_rows=4,
                      footer="pseudo masks: sky blue, static grey, transient red; foreground masks from the data set")
        print(f"\ncontact sheet: {args.sheet}")


if __name__ == "__main__":
    main()
