"""Speed against accuracy: train presets on scenes, record one point per run, plot them.

Measuring (needs only warpsky's own dependencies; warpsky importable, installed or by PYTHONPATH):

    python tools/tradeoffs.py --synth DIR [--scene NAME=DIR ...] [--presets fast balanced quality]
                              [--device cpu|cuda:0] [--runs RUNS_DIR] [--points docs/tradeoffs-points.jsonl]
                              [--common-side 128]

Each (scene, preset) is trained with ``warpsky train SCENE --preset P --device D --no-auto`` (the command
line's own code, in this process, after an untimed warm-up run that compiles the kernels) into
RUNS_DIR/SCENE-PRESET-DEVICE (replaced if present), then scored by ``warpsky eval``'s code (PSNR,
SSIM on the test split; on the generated scene against its clean truth; no LPIPS), and one JSON
line per run is appended to the points file. Each run is scored twice: at its own training size
(``psnr``, ``ssim``) and at the common size ``--common-side`` (``psnr_common``: the photos' longer
side in px, ``warpsky eval --max-side``), where a preset trained on smaller images is no longer
scored against an easier target. ``--rescore`` adds the common-size score to the points whose run
folders still exist and lack it. ``--synth DIR`` is the generated scene
``generated``; it is made first if DIR is missing, as ``warpsky synth -o DIR --photos 40 --size
128 --points 3000`` makes it.

Plotting (needs matplotlib: ``pip install 'warpsky[plot]'``):

    python tools/tradeoffs.py --plot [--points ...] [--image docs/images/tradeoffs.png] [--doc docs/tradeoffs.md]

writes wall time (log axis) against test PSNR, one panel per scene, a colour per device, each
point labelled with its preset, and rewrites the table between the markers
``<!-- tradeoffs-points:start -->`` and ``<!-- tradeoffs-points:end -->`` in the doc.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARK_START, MARK_END = "<!-- tradeoffs-points:start -->", "<!-- tradeoffs-points:end -->"
#: the generated scene of docs/results.md (``warpsky synth`` options).
SYNTH = {"photos": 40, "size": 128, "points": 3000}
#: the longer side [px] at which every run is also scored: the largest of fast / balanced / quality.
COMMON_SIDE = 128
#: point fields in table order, with their column headings.
COLUMNS = [("scene", "scene"), ("preset", "preset"), ("device_name", "device"), ("date", "date (UTC)"),
           ("iterations", "iterations"), ("max_side", "image (long side, px)"), ("gaussians", "Gaussians"),
           ("train_seconds", "train time (s)"), ("wall_seconds", "wall (s)"), ("psnr", "test PSNR (dB)"),
           ("ssim", "test SSIM"), ("psnr_common", "test PSNR at a common size (dB)"), ("render_fps", "render FPS")]


def device_name(device: str) -> str:
    """A readable name of ``device`` ("cpu" or "cuda[:N]"): the GPU's name, or the CPU model and
    its core count (from /proc/cpuinfo where there is one)."""
    if device.startswith("cuda"):
        import torch

        return torch.cuda.get_device_name(torch.device(device))
    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        found = re.search(r"^model name\s*:\s*(.+)$", cpuinfo.read_text(), re.M)
        model = found.group(1).strip() if found else model
    return f"{model} ({os.cpu_count()} cores)"


def ensure_synth(path: Path) -> Path:
    """The generated scene at ``path``, made with :data:`SYNTH` if the folder is missing."""
    if not path.exists():
        from warpsky.synth.generate import SynthConfig, generate

        print(f"generating {path} ({SYNTH})", flush=True)
        generate(path, SynthConfig(**SYNTH))
    return path


def warm_up(scene_dir: Path, device: str, runs: Path) -> None:
    """Two untimed steps of ``fast`` and an evaluation, so that Warp's kernel compilation (minutes
    for CUDA on a fresh machine; cached on disk afterwards) is in no measured time."""
    from warpsky.cli import main as warpsky
    from warpsky.eval import evaluate_run

    run_dir = runs / "warm-up"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    runs.mkdir(parents=True, exist_ok=True)
    warpsky(["train", str(scene_dir), "-o", str(run_dir), "--preset", "fast", "--iterations", "2", "--device", device,
             "--quiet"])
    evaluate_run(run_dir, device, with_lpips=False)


def measure(scene: str, scene_dir: Path, preset: str, device: str, runs: Path, common_side: int = COMMON_SIDE) -> dict:
    """Train ``preset`` on ``scene_dir`` through ``warpsky train`` and evaluate it through
    ``warpsky eval``'s code; return the point (times in seconds, PSNR in dB, SSIM in [0, 1],
    render FPS at the training size, and the PSNR at ``common_side`` px: :func:`common_score`)."""
    from warpsky.cli import main as warpsky
    from warpsky.eval import evaluate_run

    run_dir = runs / f"{scene}-{preset}-{device.replace(':', '')}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
    t0 = time.perf_counter()
    # --no-auto: the point measures the preset as it is defined (docs/tradeoffs.md measures
    # the automatic choices on their own)
    status = warpsky(["train", str(scene_dir), "-o", str(run_dir), "--preset", preset, "--device", device, "--no-auto"])
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"warpsky train stopped with status {status} on {scene}/{preset}")
    report = evaluate_run(run_dir, device, with_lpips=False)
    config = json.loads((run_dir / "config.json").read_text())
    return {"scene": scene, "preset": preset, "device": device, "device_name": device_name(device), "date": date,
            "iterations": report["step"], "max_side": config["train"]["max_side"], "gaussians": report["gaussians"],
            "train_seconds": round(report["train_seconds"], 1), "wall_seconds": round(wall, 1),
            "psnr": round(report["psnr"], 3), "ssim": round(report["ssim"], 4),
            "render_fps": round(report["render_fps"], 2), "target": report["target"], "run": str(run_dir),
            **common_score(run_dir, device, common_side)}


def common_score(run_dir: Path, device: str, side: int) -> dict:
    """``common_side`` and ``psnr_common`` [dB]: the run's test PSNR with photos of longer side
    ``side`` px (``warpsky eval --max-side``; never enlarged beyond the photos' own size)."""
    from warpsky.eval import evaluate_run

    report = evaluate_run(run_dir, device, with_lpips=False, max_side=side)
    return {"common_side": side, "psnr_common": round(report["psnr"], 3)}


def rescore(points: list[dict], device: str, side: int) -> list[dict]:
    """``points`` with :func:`common_score` added where the run folder exists and the point has
    no score at ``side`` px yet (the others unchanged)."""
    out = []
    for p in points:
        if p.get("common_side") != side and Path(p["run"]).is_dir():
            print(f"scoring {p['run']} at {side} px", flush=True)
            p = {**p, **common_score(Path(p["run"]), device, side)}
        out.append(p)
    return out


def read_points(path: Path) -> list[dict]:
    """Every point of the JSON-lines file ``path`` (none if it does not exist)."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def append_point(path: Path, point: dict) -> None:
    """Add ``point`` as the last line of ``path`` (the file is rewritten atomically)."""
    from warpsky.atomic import write_text

    old = path.read_text() if path.exists() else ""
    write_text(path, old + json.dumps(point, sort_keys=True) + "\n")


def _cell(key: str, value) -> str:
    if value is None:
        return "-"
    if key in ("train_seconds", "wall_seconds"):
        return f"{value:,.0f}"
    if key == "psnr":
        return f"{value:.2f}"
    if key == "psnr_common":
        return f"{value[0]:.2f} ({value[1]} px)"
    if key == "ssim":
        return f"{value:.3f}"
    if key == "render_fps":
        return f"{value:.1f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def _value(point: dict, key: str):
    """The value of ``key`` in the table: (PSNR, side) for the common-size score, None where a
    point has no such field (points made before it existed)."""
    if key == "psnr_common":
        return (point["psnr_common"], point["common_side"]) if "psnr_common" in point else None
    return point.get(key)


def _newest_first(date: str) -> tuple[int, ...]:
    """A sort key that puts later days ("YYYY-MM-DD ...") first."""
    return tuple(-int(x) for x in date[:10].split("-"))


def points_table(points: list[dict]) -> str:
    """A Markdown table of ``points`` (one row each, by scene, device, day (newest first), then
    iterations)."""
    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for p in sorted(points, key=lambda p: (p["scene"], p["device_name"], _newest_first(p["date"]), p["iterations"],
                                           p["wall_seconds"])):
        lines.append("| " + " | ".join(_cell(k, _value(p, k)) for k, _ in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def replace_marked(text: str, body: str) -> str:
    """``text`` with what lies between :data:`MARK_START` and :data:`MARK_END` replaced by ``body``."""
    start, end = text.find(MARK_START), text.find(MARK_END)
    if start < 0 or end < start:
        raise ValueError(f"the markers {MARK_START} ... {MARK_END} are missing")
    return text[: start + len(MARK_START)] + "\n" + body + text[end:]


def series(point: dict) -> str:
    """The measurement a point belongs to: its device and the day it was measured (the points
    of one tool run on one machine)."""
    return f"{point['device_name']}, {point['date'][:10]}"


def plot(points: list[dict], image: Path) -> None:
    """Write ``image`` (PNG): wall time (s, log axis) against test PSNR (dB), one panel per scene,
    one colour per :func:`series` (device and day; its points joined in order of iterations), each
    point labelled with its preset; the common-size scores, where points have them, as hollow
    points on a dashed line. One legend below the panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warpsky.atomic import atomic_target

    scenes = sorted({p["scene"] for p in points})
    names = sorted({series(p) for p in points}, key=lambda n: (n.rsplit(", ", 1)[1], n), reverse=True)
    colours = dict(zip(names, plt.rcParams["axes.prop_cycle"].by_key()["color"] * (len(names) // 10 + 1)))
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.5 * len(scenes), 4.2), squeeze=False)
    legend = {}
    for ax, scene in zip(axes[0], scenes):
        for name in names:
            ps = sorted((p for p in points if p["scene"] == scene and series(p) == name),
                        key=lambda p: (p["iterations"], p["wall_seconds"]))
            if not ps:
                continue
            line, = ax.plot([p["wall_seconds"] for p in ps], [p["psnr"] for p in ps], "o-", color=colours[name])
            legend.setdefault(f"{name}, scored at the training size", line)
            for p in ps:
                ax.annotate(p["preset"], (p["wall_seconds"], p["psnr"]), textcoords="offset points", xytext=(5, -10),
                            fontsize="small", color=colours[name])
            for side in sorted({p["common_side"] for p in ps if "psnr_common" in p}):
                at = [p for p in ps if p.get("common_side") == side]
                line, = ax.plot([p["wall_seconds"] for p in at], [p["psnr_common"] for p in at], "o--", mfc="none",
                                color=colours[name])
                legend.setdefault(f"{name}, scored at {side} px", line)
        ax.set_xscale("log")
        ax.set_title(scene)
        ax.set_xlabel("wall time of warpsky train (s)")
        ax.set_ylabel("test PSNR (dB)")
        ax.grid(True, which="both", alpha=0.3)
    rows = (len(legend) + 1) // 2
    fig.legend(list(legend.values()), list(legend), loc="lower center", ncol=2, fontsize="small")
    fig.tight_layout(rect=(0, 0.05 + 0.055 * rows, 1, 1))
    image.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(image) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def write_report(points: list[dict], image: Path, doc: Path) -> None:
    """The plot ``image`` and the points table in ``doc`` (between the markers), both atomically."""
    from warpsky.atomic import write_text

    if not points:
        raise SystemExit("no points to plot")
    plot(points, image)
    write_text(doc, replace_marked(doc.read_text(), points_table(points)))


def _scene_arg(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=DIR, got {text!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", type=Path, help="the generated scene's folder (made if missing); scene name 'generated'")
    ap.add_argument("--scene", type=_scene_arg, action="append", default=[], metavar="NAME=DIR",
                    help="a prepared scene folder (repeatable)")
    ap.add_argument("--presets", nargs="+", default=["fast", "balanced", "quality"])
    ap.add_argument("--device", default="cpu", help="cpu or cuda[:N] (default cpu)")
    ap.add_argument("--runs", type=Path, default=Path("tradeoff-runs"),
                    help="folder of the run folders (each replaced when measured again)")
    ap.add_argument("--points", type=Path, default=ROOT / "docs" / "tradeoffs-points.jsonl")
    ap.add_argument("--common-side", type=int, default=COMMON_SIDE,
                    help=f"longer side [px] at which every run is also scored (default {COMMON_SIDE})")
    ap.add_argument("--rescore", action="store_true",
                    help="score the points' existing run folders at --common-side instead of measuring")
    ap.add_argument("--plot", action="store_true", help="plot the points and rewrite the table instead of measuring")
    ap.add_argument("--image", type=Path, default=ROOT / "docs" / "images" / "tradeoffs.png")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "tradeoffs.md")
    args = ap.parse_args(argv)
    if args.plot:
        write_report(read_points(args.points), args.image, args.doc)
        print(f"wrote {args.image} and the table in {args.doc}")
        return 0
    if args.rescore:
        from warpsky.atomic import write_text

        points = rescore(read_points(args.points), args.device, args.common_side)
        write_text(args.points, "".join(json.dumps(p, sort_keys=True) + "\n" for p in points))
        print(f"rewrote {args.points}")
        return 0
    from warpsky.config import PRESETS

    unknown = sorted(set(args.presets) - set(PRESETS))
    if unknown:
        ap.error(f"unknown presets {unknown}; expected some of {sorted(PRESETS)}")
    scenes = ([("generated", ensure_synth(args.synth))] if args.synth else []) + args.scene
    if not scenes:
        ap.error("no scene: give --synth DIR and/or --scene NAME=DIR")
    print("warming up (kernel compilation, not measured)", flush=True)
    warm_up(scenes[0][1], args.device, args.runs)
    for k, ((scene, scene_dir), preset) in enumerate((s, p) for s in scenes for p in args.presets):
        print(f"[{k + 1}/{len(scenes) * len(args.presets)}] {scene} / {preset} on {args.device}", flush=True)
        point = measure(scene, scene_dir, preset, args.device, args.runs, args.common_side)
        append_point(args.points, point)
        print(json.dumps(point), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
