"""The full method against `warpsky train --auto` on generated scenes: wall time and test PSNR/SSIM.

    python tools/auto_vs_full.py -o /tmp/auto_vs_full [--photos 24] [--size 96] [--steps 300] [--seeds 0 1]

For each scene kind (close-ups without sky, one appearance session with sky, wide with sky and
varied appearance, close-ups with varied appearance) it generates a scene (`warpsky synth`),
trains the `fast` preset as is (`--no-auto`) and with `--auto` for each seed, one run at a time,
evaluates the test views against the clean truth (no LPIPS) and prints a Markdown table: wall
time of the whole `warpsky train` call (scene loading and, for --auto, profiling included), the
time in training steps, PSNR [dB] and SSIM. On a shared machine those times move with the other
users' load, so it then times the two configurations of each scene once more, interleaved
(10 steps of one, 10 of the other, 100 each, in one process): both see the same load.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from warpsky import cli
from warpsky.eval import evaluate_run
from warpsky.run_folder import RunDir, open_scene
from warpsky.train.loop import Trainer

KINDS = {
    "close-ups, no sky, one session": ["--views", "close", "--same-appearance"],
    "wide with sky, one session": ["--views", "wide", "--same-appearance"],
    "wide with sky, varied appearance": ["--views", "wide"],
    "close-ups, no sky, varied appearance": ["--views", "close"],
}


def interleaved_step_seconds(runs: list[Path], steps: int = 100, chunk: int = 10) -> list[float]:
    """Mean seconds per training step of fresh Trainers with the configurations of ``runs``,
    timed in turns of ``chunk`` steps (``steps`` each)."""
    trainers = []
    for run in runs:
        meta, cfg = RunDir(run).read_config()
        trainers.append(Trainer(open_scene(meta["scene"], cfg), cfg))
    seconds = [0.0] * len(trainers)
    for _ in range(steps // chunk):
        for k, trainer in enumerate(trainers):
            t0 = time.perf_counter()
            for _ in range(chunk):
                trainer.train_step(psnr=False)  # timed without the log-only PSNR ops (both sides alike)
            seconds[k] += time.perf_counter() - t0
    return [s / (steps // chunk * chunk) for s in seconds]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--out", required=True, help="folder for the scenes and runs")
    ap.add_argument("--photos", type=int, default=24)
    ap.add_argument("--size", type=int, default=96, help="generated image width in px")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--timing-only", action="store_true", help="only the interleaved timing of existing runs")
    ap.add_argument("--kinds", nargs="+", choices=range(len(KINDS)), type=int, default=list(range(len(KINDS))),
                    help="which scene kinds (0-based, in the order above)")
    args = ap.parse_args()
    out = Path(args.out)
    rows = []
    for k in [] if args.timing_only else args.kinds:
        kind, flags = list(KINDS.items())[k]
        scene = out / f"scene{k}"
        if not scene.is_dir():
            cli.main(["synth", "-o", str(scene), "--photos", str(args.photos), "--size", str(args.size), *flags])
        for seed in args.seeds:
            for mode in ("--no-auto", "--auto"):
                run = out / f"run{k}_{mode.strip('-')}_{seed}"
                t0 = time.perf_counter()
                cli.main(["train", str(scene), "-o", str(run), "--preset", "fast", "--iterations", str(args.steps),
                          "--seed", str(seed), "--quiet", mode])
                wall = time.perf_counter() - t0
                report = evaluate_run(run, with_lpips=False)
                model = json.loads((run / "config.json").read_text())["model"]
                rows.append({"kind": kind, "seed": seed, "mode": mode, "sky": model["sky_module"],
                             "appearance": model["appearance_model"], "wall": wall,
                             "train_seconds": report["train_seconds"], "psnr": report["psnr"], "ssim": report["ssim"]})
                print(json.dumps(rows[-1]), flush=True)
    print("\n| scene | seed | run | sky | appearance | wall time | in steps | test PSNR | test SSIM |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['kind']} | {r['seed']} | `{r['mode']}` | {'on' if r['sky'] else 'off'} | "
              f"{'on' if r['appearance'] else 'off'} | {r['wall']:.0f} s | {r['train_seconds']:.0f} s | "
              f"{r['psnr']:.2f} | {r['ssim']:.3f} |")
    print("\n| scene | s/step `--no-auto` | s/step `--auto` | saved |")
    print("|---|---|---|---|")
    for k in args.kinds:
        full, auto = interleaved_step_seconds([out / f"run{k}_{m}_{args.seeds[0]}" for m in ("no-auto", "auto")])
        print(f"| {list(KINDS)[k]} | {full:.3f} | {auto:.3f} | {100 * (1 - auto / full):.0f} % |", flush=True)


if __name__ == "__main__":
    main()
