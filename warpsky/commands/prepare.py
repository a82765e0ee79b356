"""``warpsky prepare PHOTOS_DIR -o SCENE_DIR``: pose photos (if needed), pseudo masks, split."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "prepare",
        help="make a scene folder: COLMAP poses (SfM when missing), sky/static/transient masks, split",
        description="Reads PHOTOS_DIR (a COLMAP scene with sparse/ and images/, or plain photos that are "
        "posed with pycolmap on the CPU) and writes SCENE_DIR with images/, masks/, sparse/0/, split.tsv "
        "and contact_sheet.png. The input folder is not modified.",
    )
    p.add_argument("photos", help="input folder (COLMAP scene or photos)")
    p.add_argument("-o", "--out", required=True, help="scene folder to write")
    p.add_argument("--backend", default="deeplab-ade20k", choices=["deeplab-ade20k", "transformers", "masks"],
                   help="pseudo-mask backend (default deeplab-ade20k)")
    p.add_argument("--model", help="TFLite file or folder (deeplab-ade20k), checkpoint name or folder "
                   "(transformers), or the folder of masks (masks)")
    p.add_argument("--mask-format", default="pseudo", choices=["pseudo", "ade20k", "sky-binary"],
                   help="format of the masks backend's files (default pseudo: 0 transient, 1 static, 2 sky)")
    p.add_argument("--classes", default="default",
                   help="'default', 'paper' (static = building only) or 'sky=a,b;static=c,d' by ADE20K name")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--split", help="NeRF-W .tsv split file")
    g.add_argument("--test-every", type=int, default=8, help="every k-th photo (sorted) is a test photo (default 8)")
    g.add_argument("--test-list", help="text file with one test photo name a line")
    p.add_argument("--max-image-size", type=int, default=1600, help="long side for SfM feature extraction (px)")
    p.add_argument("--matcher", default="auto", choices=["auto", "exhaustive", "vocabtree"],
                   help="SfM matching: auto = exhaustive up to 150 photos, else vocabulary tree")
    p.add_argument("--vocab-tree", help="COLMAP vocabulary tree file for --matcher vocabtree")
    p.add_argument("--track-check", action="store_true",
                   help="relabel transient regions that hold SfM-tracked keypoints as static: what was matched across "
                        "photos stood still (a statue the segmenter calls a person); off by default (docs/data.md)")
    p.add_argument("--force", action="store_true", help="replace SCENE_DIR if it exists")
    p.set_defaults(run=run)


def run(args) -> int:
    import sys
    from pathlib import Path

    from ..data.prepare import check_folders, prepare_scene
    from ..data.split import read_test_list
    from ..segment.backends import make_backend
    from ..segment.classes import ClassSets

    check_folders(args.photos, args.out, args.force)  # before the segmentation model is looked for
    if args.split:
        split = args.split
    elif args.test_list:
        split = read_test_list(args.test_list)
    else:
        split = args.test_every
    options = {"format": args.mask_format} if args.backend == "masks" else {}
    backend = make_backend(args.backend, ClassSets.parse(args.classes), model=args.model, **options)
    model = str(Path(args.model).resolve()) if args.model and Path(args.model).exists() else args.model
    segmentation = {"backend": args.backend, "model": model, "classes": args.classes}
    summary = prepare_scene(args.photos, args.out, backend, split=split, overwrite=args.force, segmentation=segmentation,
                            sfm_options={"max_image_size": args.max_image_size, "matcher": args.matcher,
                                         "vocab_tree": args.vocab_tree}, track_check=args.track_check)
    if summary["left_out"]:
        print(f"warning: left {len(summary['left_out'])} photo(s) that cannot be read out of the scene: "
              f"{'; '.join(summary['left_out'].values())}", file=sys.stderr)
    if summary.get("unregistered_test"):
        print(f"warning: {len(summary['unregistered_test'])} photo(s) of {args.test_list} were not registered and "
              f"are not in the scene: {', '.join(summary['unregistered_test'][:5])}", file=sys.stderr)
    share = summary["pixel_share"]
    print(f"{args.out}: {summary['registered']} of {summary['photos']} photos registered ({summary['posed_by']}), "
          f"{summary['test']} test; pixels sky {share['sky']:.1%}, static {share['static']:.1%}, "
          f"transient {share['transient']:.1%}; contact sheet {Path(args.out) / 'contact_sheet.png'}")
    if "track_check" in summary:
        tc = summary["track_check"]
        print(f"track check: {tc['regions']} transient region(s) holding SfM points made static ({tc['pixel_share']:.1%} "
              f"of the pixels); {len(tc['unchecked'])} photo(s) with too few static points to check")
    return 0
