"""``warpsky eval RUN_DIR``: PSNR / SSIM / LPIPS on the test split, render FPS; writes eval.json and eval.md."""

from __future__ import annotations

from .device import add_device_option


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a run on its test photos (PSNR, SSIM, LPIPS if available, FPS); writes RUN_DIR/eval.json",
        description="Each test photo's appearance comes from its own photo through the encoders; --half uses the "
        "left half for the appearance and scores the right half (NeRF-W protocol); --half --fit-appearance STEPS "
        "also fits the encoders' codes to the left half first (as NeRF-W and WildGaussians evaluate).",
    )
    p.add_argument("run_dir", help="run folder written by `warpsky train`")
    add_device_option(p)
    p.add_argument("--half", action="store_true", help="NeRF-W protocol: appearance from the left half, metrics on the right")
    p.add_argument("--target", default="auto", choices=["auto", "photo", "clean"],
                   help="score against the photo or a generated scene's truth/clean (auto: clean when present)")
    p.add_argument("--split", default="test", choices=["test", "train"],
                   help="photos to score (default test; train shows how well the training photos are fitted)")
    p.add_argument("--no-lpips", action="store_true", help="skip LPIPS")
    p.add_argument("--no-colour-match", action="store_true",
                   help="without the building colour match (the Gaussians' colour fitted to each test photo's static "
                        "pixels, on by default); writes eval*_no_colour_match.json beside the main report")
    p.add_argument("--max-side", type=int, default=None, metavar="PX",
                   help="render and score at photos of this longer side [px] instead of the training size (a common "
                        "size for runs trained at different sizes; 0: full size; photos are never enlarged); writes "
                        "eval*_atPX.json (eval*_full_size.json for 0 and for a PX that no photo exceeds)")
    p.add_argument("--fit-appearance", type=int, default=0, metavar="STEPS",
                   help="with --half: fit each test photo's appearance codes (l_s, l_b) to its left half by STEPS "
                        "Adam steps on the training's photometric loss before scoring the right half, everything "
                        "else frozen (default 0: off); writes eval*_half_fitSTEPS.json beside the main report")
    p.add_argument("--fit-rate", type=float, default=None, metavar="LR",
                   help="Adam's learning rate for --fit-appearance (default 0.01)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    from warpsky.eval import evaluate_run, markdown_table

    if args.fit_rate is not None and not args.fit_appearance:
        raise ValueError("--fit-rate sets the rate of --fit-appearance STEPS, which is not given")
    rate = {} if args.fit_rate is None else {"fit_rate": args.fit_rate}
    report = evaluate_run(args.run_dir, args.device, half=args.half, target=args.target, with_lpips=not args.no_lpips,
                          split=args.split, progress=not args.quiet, colour_match=not args.no_colour_match,
                          max_side=args.max_side, fit_steps=args.fit_appearance, **rate)
    print(markdown_table(report), end="")
    return 0
