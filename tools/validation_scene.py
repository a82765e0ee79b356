"""A validation scene: choose settings without looking at the test photos.

Writes OUT, a scene folder without SCENE's test photos, in which every k-th training photo
(sorted by name, the first included) is held out as OUT's test photo: train and evaluate on OUT
with the usual commands (`warpsky train OUT ...`, `warpsky eval RUN [--half]`) to compare
settings, then report the chosen setting on SCENE's own test photos once.

    python tools/validation_scene.py SCENE OUT [--every 8]

OUT holds ``sparse/0/`` (SCENE's model with its test photos taken out, and with them the points
that too few of the other photos see, as COLMAP drops them), ``images`` and
``masks`` (links to SCENE's folders), ``split.tsv`` and ``validation.json`` (the source scene,
k, the held-out names). SCENE is not written to.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from warpsky.atomic import atomic_dir, write_text
from warpsky.data import colmap
from warpsky.data.prepare import find_model
from warpsky.data.scene import Scene
from warpsky.data.split import split_every_k, write_nerfw_tsv


def validation_scene(scene_dir: str | os.PathLike, out_dir: str | os.PathLike, every: int = 8) -> dict:
    """Write the validation scene of ``scene_dir`` to ``out_dir`` (module doc); returns what
    validation.json records. ValueError when the scene has too few training photos to hold
    one out and keep one."""
    scene_dir, out_dir = Path(scene_dir).resolve(), Path(out_dir)
    scene = Scene.load(scene_dir, max_side=8)  # the split and the model's names; the size is irrelevant
    train = sorted(scene.views[i].name for i in scene.indices("train"))
    test = {scene.views[i].name for i in scene.indices("test")}
    split = split_every_k(train, every)
    held = sorted(n for n, s in split.items() if s == "test")
    if len(held) == len(train):
        raise ValueError(f"{scene_dir} has {len(train)} training photo(s): none would be left to train on")
    rec = colmap.read_model(find_model(scene_dir))
    for im in list(rec.images.values()):
        if im.name in test:
            rec.deregister_frame(im.frame_id)
    record = {"source": str(scene_dir), "every": every, "held_out": held, "train": len(train) - len(held),
              "test_photos_left_out": len(test)}
    with atomic_dir(out_dir) as tmp:
        (tmp / "sparse" / "0").mkdir(parents=True)
        rec.write(tmp / "sparse" / "0")
        for folder in ("images", "masks"):
            if (scene_dir / folder).is_dir():
                os.symlink(scene_dir / folder, tmp / folder)
        write_nerfw_tsv(tmp / "split.tsv", split, dataset=f"validation of {scene_dir.name}")
        write_text(tmp / "validation.json", json.dumps(record, indent=1))
    return record


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="a scene folder (warpsky prepare / warpsky synth)")
    ap.add_argument("out", help="the validation scene to write (must not exist)")
    ap.add_argument("--every", type=int, default=8, help="every k-th training photo is held out (default 8)")
    args = ap.parse_args()
    if Path(args.out).exists():
        print(f"error: {args.out} exists; choose a new folder", file=sys.stderr)
        return 2
    r = validation_scene(args.scene, args.out, args.every)
    print(f"{args.out}: {r['train']} training and {len(r['held_out'])} held-out photos, without the "
          f"{r['test_photos_left_out']} test photos of {r['source']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
