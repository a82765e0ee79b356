"""Held-out quality of a few settings over several seeds, side by side on one machine.

    python tools/quality_seeds.py SCENE --work DIR --seeds 0 1 2 \\
        --variant 'now:' --variant 'crop1:--appearance-crop 1.0' --variant 'base:--baseline' \\
        [--train-args '--preset default --max-side 626 --iterations 7000'] [--device cuda] \\
        [--parallel 6] [--fit 100]

Each (variant, seed) is one ``warpsky train SCENE -o DIR/NAME-sSEED --device D --seed SEED
TRAIN_ARGS VARIANT_FLAGS --quiet`` process, up to ``--parallel`` at a time; a variant's flags may
start with ``@PATH`` to train on another scene (the same photos with other masks, say). Each
finished run is scored by ``warpsky eval`` (full protocol), ``eval --half`` and, with ``--fit N``,
``eval --half --fit-appearance N`` (not for ``--baseline`` runs). A progress bar counts finished
runs and shows each running one's last logged step. At the end DIR/table.md holds one row per run
(full PSNR and SSIM, half, fitted half, the held-out and training PSNR at the last logged
evaluation and their gap, Gaussians, train seconds) and each variant's mean; it is printed too.
A run folder that already holds eval.json is scored again, not retrained (one without it is
trained, and ``warpsky train`` refuses a folder that exists: remove a run cut short first).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from warpsky.atomic import write_text


@dataclass(frozen=True)
class Run:
    """One (variant, seed): its run folder, scene and ``warpsky train`` flags."""

    variant: str
    seed: int
    folder: Path
    scene: str
    flags: tuple[str, ...]

    @property
    def baseline(self) -> bool:
        return "--baseline" in self.flags


def parse_variant(text: str, scene: str) -> tuple[str, str, list[str]]:
    """``NAME:FLAGS`` -> (name, scene, flags); FLAGS may start with ``@PATH`` (another scene)."""
    name, sep, rest = text.partition(":")
    if not sep or not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"--variant must be NAME:FLAGS with NAME of letters, digits, - and _, got {text!r}")
    flags = shlex.split(rest)
    if flags and flags[0].startswith("@"):
        scene, flags = flags[0][1:], flags[1:]
    return name, scene, flags


def plan(scene: str, variants: list[str], seeds: list[int], work: Path, train_args: list[str]) -> list[Run]:
    """The runs, variant by variant, seed by seed."""
    runs, names = [], set()
    for text in variants:
        name, where, flags = parse_variant(text, scene)
        if name in names:
            raise ValueError(f"variant {name!r} is given twice")
        names.add(name)
        runs += [Run(name, s, work / f"{name}-s{s}", where, tuple(train_args + flags)) for s in seeds]
    return runs


def commands(run: Run, device: str, fit: int) -> list[list[str]]:
    """The train command (none when the run folder is already scored) and the evaluations."""
    warpsky = [sys.executable, "-m", "warpsky"]
    out = [] if (run.folder / "eval.json").is_file() else [
        warpsky + ["train", run.scene, "-o", str(run.folder), "--device", device, "--seed", str(run.seed),
                   "--quiet", *run.flags]]
    ev = warpsky + ["eval", str(run.folder), "--device", device, "--quiet", "--no-lpips"]
    out += [ev, ev + ["--half"]]
    if fit and not run.baseline:
        out.append(ev + ["--half", "--fit-appearance", str(fit)])
    return out


def last_step(run: Run) -> int | None:
    """The last step in the run's metrics.jsonl (None before its first line)."""
    try:
        lines = (run.folder / "metrics.jsonl").read_text().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            return int(json.loads(line)["step"])
        except (ValueError, KeyError, TypeError):
            continue
    return None


def run_all(runs: list[Run], device: str, fit: int, parallel: int) -> dict[Run, int]:
    """Run every run's commands in order, ``parallel`` runs at a time; {run: exit status}."""
    waiting, active, done = list(runs), {}, {}
    with tqdm(total=len(runs), desc="runs", unit="run", mininterval=5) as bar:
        while waiting or active:
            while waiting and len(active) < parallel:
                r = waiting.pop(0)
                r.folder.parent.mkdir(parents=True, exist_ok=True)
                script = " && ".join(shlex.join(c) for c in commands(r, device, fit))
                log = open(r.folder.parent / f"{r.folder.name}.log", "w")
                active[r] = (subprocess.Popen(["bash", "-c", script], stdout=log, stderr=subprocess.STDOUT), log)
            for r, (proc, log) in list(active.items()):
                if proc.poll() is not None:
                    log.close()
                    done[r] = proc.returncode
                    del active[r]
                    bar.update(1)
            bar.set_postfix_str(" ".join(f"{r.folder.name}:{last_step(r)}" for r in active))
            time.sleep(1)
    return done


def read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def row(run: Run, fit: int) -> dict:
    """What table.md shows of one run (None where a report is missing)."""
    full, half = read(run.folder / "eval.json"), read(run.folder / "eval_half.json")
    fitted = read(run.folder / f"eval_half_fit{fit}.json") if fit else None
    last = None
    for line in (run.folder / "metrics.jsonl").read_text().splitlines() if (run.folder / "metrics.jsonl").is_file() else []:
        entry = json.loads(line)
        last = entry if "eval" in entry and "eval_train" in entry else last
    return {"run": run.folder.name, "variant": run.variant,
            "full": full and full["psnr"], "ssim": full and full["ssim"], "half": half and half["psnr"],
            "fitted": fitted and fitted["psnr"], "step": last and last["step"],
            "test": last and last["eval"]["psnr"], "train": last and last["eval_train"]["psnr"],
            "gap": last and last["gap"], "gaussians": full and full["gaussians"],
            "seconds": full and full["train_seconds"]}


COLUMNS = (("run", "run"), ("full", "full"), ("ssim", "SSIM"), ("half", "half"), ("fitted", "fitted half"),
           ("step", "last eval step"), ("test", "test there"), ("train", "train there"), ("gap", "gap"),
           ("gaussians", "Gaussians"), ("seconds", "train s"))


def table(rows: list[dict]) -> str:
    """Markdown: the rows, then each variant's mean of every numeric column."""
    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, str):
            return v
        if isinstance(v, int):
            return f"{v:,}"
        return f"{v:.3f}" if abs(v) < 1 else f"{v:.2f}"
    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(r[k]) for k, _ in COLUMNS) + " |" for r in rows]
    for variant in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == variant]
        mean = {k: (statistics.mean(v) if (v := [r[k] for r in mine if r[k] is not None]) else None)
                for k, _ in COLUMNS[1:]}
        mean = {k: (round(v) if k in ("step", "gaussians") and v is not None else v) for k, v in mean.items()}
        lines.append(f"| **{variant}, mean of {len(mine)}** | " + " | ".join(fmt(mean[k]) for k, _ in COLUMNS[1:]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="the scene folder the variants train on (unless one names another)")
    ap.add_argument("--work", required=True, help="folder of the runs, their logs and table.md")
    ap.add_argument("--variant", action="append", required=True, metavar="NAME:FLAGS",
                    help="a setting: its name and warpsky train flags ('NAME:' for none; '@SCENE' first for another scene)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--train-args", default="", help="warpsky train flags every run gets (preset, size, steps)")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--parallel", type=int, default=1, help="runs at a time (default 1)")
    ap.add_argument("--fit", type=int, default=0, metavar="STEPS", help="also eval --half --fit-appearance STEPS")
    args = ap.parse_args(argv)
    if args.parallel < 1 or args.fit < 0:
        ap.error("--parallel must be >= 1 and --fit >= 0")
    try:
        runs = plan(args.scene, args.variant, args.seeds, Path(args.work), shlex.split(args.train_args))
    except ValueError as exc:
        ap.error(str(exc))
    status = run_all(runs, args.device, args.fit, args.parallel)
    failed = [r.folder.name for r in runs if status[r] != 0]
    text = table([row(r, args.fit) for r in runs])
    write_text(Path(args.work) / "table.md", text)
    print(text, end="")
    if failed:
        print(f"failed: {', '.join(failed)} (see their .log beside them in {args.work})", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
