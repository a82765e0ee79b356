"""``warpsky render RUN_DIR -o OUT``: frames (and an MP4) of a trained run under a chosen appearance."""

from __future__ import annotations

from .device import add_device_option


def add_photo_options(p) -> None:
    """--mask / --backend / --backend-model / --resize: how a photo outside the scene is read."""
    p.add_argument("--mask", help="label map PNG (0 transient, 1 static, 2 sky) of a photo that is not in the scene")
    p.add_argument("--backend", choices=["deeplab-ade20k", "transformers"],
                   help="segment a photo that is not in the scene with this pseudo-mask backend")
    p.add_argument("--backend-model", help="the backend's model file or checkpoint (as `warpsky prepare --model`)")
    p.add_argument("--resize", action="store_true",
                   help="scale a photo of another size to the scene photo size of the closest aspect ratio")
    add_device_option(p)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a run under a photo's appearance, an interpolation of two, or an explicit sky cubemap",
        description="Writes OUT/frame_NNNN.png and, for camera paths (orbit, JSON) and interpolations, OUT/video.mp4. "
        "See docs/rendering.md.",
    )
    p.add_argument("run_dir", help="run folder written by `warpsky train`")
    p.add_argument("-o", "--out", required=True, help="output folder")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--appearance", metavar="PHOTO", help="the appearance of this photo (in the scene or not)")
    src.add_argument("--embedding-from", metavar="IMG_A", help="interpolate from this photo's embeddings (with --to)")
    src.add_argument("--cubemap", metavar="SKY", help="explicit sky (EXR/HDR/PNG cubemap): the background and the "
                     "fine sky encoder's input; embeddings: the training photos' mean")
    p.add_argument("--to", metavar="IMG_B", help="interpolation end photo")
    p.add_argument("--steps", type=int, default=30, help="interpolation steps, both ends included (default 30)")
    p.add_argument("--layout", choices=["cross", "strip", "faces"], help="layout of --cubemap (default: detected)")
    p.add_argument("--cameras", default="test", help="test, train (the training cameras, as refined where the run "
                   "was trained with --lr-pose), orbit or a JSON camera file (default test)")
    p.add_argument("--view", type=int, help="render only camera number VIEW (0-based) of --cameras")
    p.add_argument("--save-cameras", metavar="FILE.json", help="also write the cameras rendered (after --view) as a "
                   "JSON camera file that --cameras reads: an orbit to edit, or a run's refined training cameras")
    p.add_argument("--frames", type=int, help="orbit frames (default: --steps when interpolating, else 60)")
    p.add_argument("--fps", type=float, default=24.0, help="MP4 frame rate (default 24)")
    p.add_argument("--no-video", action="store_true", help="PNG frames only")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_photo_options(p)
    p.set_defaults(run=run)


def photo_appearance(run, args, photo):
    """The appearance of ``photo`` in ``run`` (a TrainedRun) with the --mask/--backend/--resize
    options (a run that models no appearance ignores the photo, with a note on stderr)."""
    import sys

    from warpsky.novel.sources import photo_appearance as appearance

    if not run.model.models_appearance:
        print(f"note: {args.run_dir} models no appearance (a baseline, or trained with appearance modelling off): "
              f"{photo} is not read, every view has the run's one appearance", file=sys.stderr)

    backend = None
    if args.backend is not None:
        from warpsky.segment.backends import make_backend

        backend = make_backend(args.backend, model=args.backend_model)
    return appearance(run, photo, mask=args.mask, backend=backend, resize=args.resize)


def check_arguments(args) -> None:
    """ValueError naming the option when the command line asks for something it cannot mean,
    before the run is opened."""
    import math

    if args.embedding_from and not args.to:
        raise ValueError("--embedding-from needs --to IMG_B")
    if args.to and not args.embedding_from:
        raise ValueError("--to IMG_B goes with --embedding-from IMG_A (an interpolation between two photos)")
    if args.frames is not None:
        if args.cameras != "orbit":
            raise ValueError(f"--frames sets the frames of --cameras orbit, not of --cameras {args.cameras}")
        if args.frames < 1:
            raise ValueError(f"--frames must be >= 1, got {args.frames}")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps must be a positive frame rate, got {args.fps}")


def run(args) -> int:
    from pathlib import Path

    from warpsky.model import open_run
    from warpsky.novel import cameras, frames, sources

    check_arguments(args)
    run = open_run(args.run_dir, args.device)
    if args.appearance:
        apps = [photo_appearance(run, args, args.appearance)]
    elif args.embedding_from:
        sources.require_embeddings(run.model)
        a, b = (photo_appearance(run, args, p) for p in (args.embedding_from, args.to))
        apps = sources.interpolate(run.model, a, b, args.steps)
    else:
        sky = sources.load_sky(args.cubemap, run.cfg.model.cubemap_size, args.layout)
        apps = [sources.sky_appearance(run, sky)]
    orbit_frames = args.frames if args.frames is not None else (len(apps) if len(apps) > 1 else None)
    cams = cameras.cameras(run.scene, args.cameras, orbit_frames, run.pose_corrections)
    if args.view is not None:
        if not 0 <= args.view < len(cams):
            raise ValueError(f"--view {args.view}: --cameras {args.cameras} has {len(cams)} cameras")
        cams = [cams[args.view]]
    if args.save_cameras:
        cameras.write_cameras_json(args.save_cameras, cams)
    pairs = frames.pair_up(cams, apps)
    pngs = frames.render_frames(run.model, pairs, args.out, progress=not args.quiet)
    sequence = len(apps) > 1 or args.cameras not in ("test", "train")
    video = None
    if sequence and len(pngs) > 1 and not args.no_video:
        video = frames.write_mp4(Path(args.out) / "video.mp4", pngs, args.fps, progress=not args.quiet)
    print(f"wrote {len(pngs)} frames to {args.out}" + (f" and {video}" if video else ""))
    return 0
