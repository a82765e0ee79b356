"""``warpsky export-sky`` and ``warpsky export-ply``: one appearance's sky cubemap (EXR) and baked
Gaussians (3DGS PLY, .splat or .spz by the suffix of -o)."""

from __future__ import annotations

from .render import add_photo_options, photo_appearance


def register(subparsers) -> None:
    sky = subparsers.add_parser(
        "export-sky", help="write the sky cubemap the model predicts for a photo as a linear-light EXR",
        description="The neural sky of PHOTO's sky embedding, sRGB-decoded to linear light. See docs/rendering.md.")
    sky.add_argument("run_dir", help="run folder written by `warpsky train`")
    sky.add_argument("--appearance", metavar="PHOTO", required=True, help="photo whose sky is exported")
    sky.add_argument("-o", "--out", required=True, help="EXR path (the base name of six files for --layout faces)")
    sky.add_argument("--layout", default="cross", choices=["cross", "strip", "faces"], help="default cross")
    add_photo_options(sky)
    sky.set_defaults(run=run_sky)

    ply = subparsers.add_parser(
        "export-ply", help="write the Gaussians with a photo's appearance baked in: 3DGS PLY, .splat or .spz",
        description="Colours of PHOTO's appearance baked into the SH; no sky. The suffix of OUT picks the format: "
        ".ply (standard 3DGS PLY), .splat (antimatter15's 32-byte records), .spz (Niantic's). See docs/rendering.md.")
    ply.add_argument("run_dir", help="run folder written by `warpsky train`")
    ply.add_argument("--appearance", metavar="PHOTO",
                     help="photo whose appearance is baked (needed for runs that model appearance)")
    ply.add_argument("-o", "--out", required=True, help="output file: scene.ply, scene.splat or scene.spz")
    add_photo_options(ply)
    ply.set_defaults(run=run_ply)


def run_sky(args) -> int:
    from warpsky.model import open_run
    from warpsky.novel.export import export_sky

    from warpsky.skyio.files import check_cubemap_path

    try:  # before the run is opened
        check_cubemap_path(args.out)
    except ValueError as err:
        raise ValueError(f"-o {err}") from None
    app = photo_appearance(open_run(args.run_dir, args.device), args, args.appearance)
    export_sky(app, args.out, args.layout)
    print(f"wrote {args.out} ({args.layout}, {app.sky_cubemap.shape[-1]} px faces, linear light)")
    return 0


def run_ply(args) -> int:
    from warpsky.model import open_run
    from warpsky.novel.export import export_gaussians, gaussian_writer
    from warpsky.novel.sources import fixed_appearance

    try:  # before the run is opened
        gaussian_writer(args.out)
    except ValueError as err:
        raise ValueError(f"-o {err}") from None
    run = open_run(args.run_dir, args.device)
    model = run.model
    if args.appearance:
        app = photo_appearance(run, args, args.appearance)
    else:
        if model.models_appearance:
            raise ValueError(f"{args.run_dir} models appearance, so its colours depend on a photo: "
                             "pass --appearance PHOTO (a photo of the scene or another one)")
        app = fixed_appearance(model) if model.networks is not None else None  # masks only, or the baseline's own colours
    n = export_gaussians(model, app, args.out)
    print(f"wrote {args.out} ({n} Gaussians, SH degree {model.sh_degree})")
    return 0
