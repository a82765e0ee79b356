"""``warpsky synth -o SCENE_DIR``: make a generated in-the-wild scene with known truth."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "synth",
        help="generate a small in-the-wild scene (photos, masks, COLMAP model, split, truth/)",
        description="Render a textured building under changing skies, exposures and white balance, "
        "with people and cars in front, by an independent ray caster; write a scene folder plus truth/.",
    )
    p.add_argument("-o", "--out", required=True, help="output scene folder")
    p.add_argument("--photos", type=int, default=40, help="number of photos (default 40)")
    p.add_argument("--size", type=int, default=160, help="image width in px; height is 3/4 of it (default 160)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--test-every", type=int, default=8, help="every k-th photo is a test photo (default 8)")
    p.add_argument("--points", type=int, default=4000, help="sparse points on the surfaces (default 4000)")
    p.add_argument("--supersample", type=int, default=2, help="rays per pixel along each axis (default 2)")
    p.add_argument("--transients", type=int, nargs=2, default=(3, 6), metavar=("MIN", "MAX"),
                   help="people/cars per photo (default 3 6)")
    p.add_argument("--views", choices=["wide", "close"], default="wide",
                   help="wide: the building against the sky; close: close-ups with next to no sky")
    p.add_argument("--same-appearance", action="store_true",
                   help="every photo with the reference appearance (one capture session)")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.set_defaults(run=run)


def run(args) -> int:
    import json
    from pathlib import Path

    from ..synth.generate import SynthConfig, generate

    cfg = SynthConfig(photos=args.photos, size=args.size, seed=args.seed, test_every=args.test_every,
                      supersample=args.supersample, points=args.points,
                      min_transients=args.transients[0], max_transients=args.transients[1],
                      vary_appearance=not args.same_appearance, views=args.views)
    out = generate(args.out, cfg, overwrite=args.force)
    meta = json.loads((Path(out) / "truth" / "appearance.json").read_text())
    n_test = sum(p["split"] == "test" for p in meta["photos"].values())
    print(f"wrote {out}: {cfg.photos} photos ({n_test} test), truth in {Path(out) / 'truth'}, "
          f"contact sheet {Path(out) / 'contact_sheet.png'}")
    return 0
