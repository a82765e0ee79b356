"""Training speed: warpsky's plain 3DGS baseline, warpsky's method and gsplat's plain 3DGS loop on
the same scene, the same card and in the same run; it/s, peak device memory and where a step's
time goes; the table is appended to docs/benchmarks.md.

    python tools/bench_train.py SCENE --device cuda --max-side 626 --iterations 7000
    python tools/bench_train.py SCENE --device cpu --max-side 64 --iterations 50 --runs baseline method

gsplat (CUDA only) comes from its PyPI wheel, JIT-built at first use as tools/bench_gsplat.py says;
nothing of it is committed. Its loop here is gsplat's usual plain 3DGS: the same initial Gaussians
as warpsky's (sparse points, nearest-neighbour scales, SH degree 3 rising a band at a time), one
Adam per parameter with 3DGS's rates (fused, as warpsky's), ``gsplat.DefaultStrategy`` with its
defaults but the schedule of warpsky's runs (both the 3DGS schedule scaled to the run's length),
and 0.8 L1 + 0.2 D-SSIM over a black background. gsplat 1.5.3's ``DefaultStrategy`` never runs its
periodic opacity reset (its condition ``step % self.reset_every == 0 & step > 0`` parses as a
chained comparison ending in ``0 > 0``): the loop probes the installed strategy for that
(:func:`gsplat_resets_opacities`) and, where it skips the reset, applies it with gsplat's own
``reset_opa`` on the strategy's schedule, so that both loops run 3DGS's schedule (without it, on
the statue at 626 px, gsplat's loop grew 691k Gaussians against warpsky's 97k and scored 1.4 dB
less: docs/results.md, 2026-12-22). Both loops use warpsky's D-SSIM
(``warpsky.losses.masked_dssim``: fused Warp kernels on CUDA, as gsplat's own trainer uses the
fused-ssim package), so the comparison is of the rest of the step.

A few steps of a throwaway trainer come first (Warp's kernels compiled or loaded, cuBLAS and cuDNN
started). Each run then trains ``--iterations`` steps timed as a whole (it/s over the run, the photo
draws and densification included; the host time of its densification, refines and their waits for
the device included, is reported a step), then ``--profile-steps`` more steps with a device
synchronisation after each stage, which gives the share of a step per stage (the synchronisations
make those steps slower than the timed ones; read the shares, not the sums). Those steps come after
the run, past the scaled schedule's ``refine_stop``: their densification stage holds no refine,
which the timed run's column does. Each warpsky run's line names the CUDA graphs its trainer
runs (``Trainer.graphs``; none on the CPU, or where a capture failed). ``--host-profile N`` then runs N more
steps under cProfile (the Python functions with the most time of their own, and who calls the
first five of them) and N under
torch.profiler (the torch ops by host time, and the device time per step), and on CUDA one step with
torch's sync debug mode, which lists where a step waits for the device: where the host time of a
step goes, which the per-stage table cannot split. ``--eval`` scores each run's Gaussians on the
scene's test photos at the end (``warpsky.eval.evaluate_views``, full and NeRF-W half protocols;
gsplat's Gaussians are rendered by warpsky's rasteriser for it, whose images differ from gsplat's by
about 1e-3).

``--count-ops N`` times nothing: for each warpsky run it counts the torch ops (and Warp launches)
of N steps by phase (forward, backward, after) and by the warpsky function that issued them
(``tools/op_count.py``), on a trainer of the ``default`` preset with its own 30,000-step schedule
after two uncounted steps (so no counted step refines), and prints the tables. The counted steps
are ones the driver does not log (9 of 10 at ``log_every`` 10), so no PSNR is measured in them.
``--count-at S`` counts steps S, S+1, ... instead: the trainer's step counter is set to S after
the two uncounted steps (the SH degree, the learning rates and the densification follow it; the
Gaussians stay those of step 2), e.g. 15,002 for steps after the schedule's ``refine_stop``
(15,000). No GPU needed:

    python tools/bench_train.py SCENE --device cpu --max-side 64 --count-ops 4 --runs baseline method
    python tools/bench_train.py SCENE --device cpu --max-side 64 --count-ops 4 --count-at 15002 --runs baseline method

On the CPU kornia's SSIM (``warpsky.losses._dssim``, about 180 ops) stands in for CUDA's two
fused launches.

A run that raises a RuntimeError is reported under the table with its message, the runs after it
still run, and the call exits non-zero; where the method's warm-up fails, the baseline's warms up.

The run ``method-eager`` is the method with ``TrainConfig.cuda_graphs`` off (its photo encoders,
neural sky, fine sky encoder and appearance MLP eager, warpsky/train/graphs.py): ``--runs baseline
method method-eager`` measures what the graphs buy on one card in one run.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import statistics
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Callable

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_raster import machine_line  # noqa: E402
from op_count import count_ops  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: the runs by default; "method-eager" is the method without its CUDA graphs
#: (TrainConfig.cuda_graphs off), to compare with it in one run
DEFAULT_RUNS = ("gsplat", "baseline", "method")
RUNS = (*DEFAULT_RUNS, "method-eager")


class StageClock:
    """Milliseconds per named stage, each ended by a device synchronisation. Inside a "step"
    stage the times of each stage add up over the step (a stage run several times a step, such
    as one Adam per parameter, counts once with its sum), and "other" is the rest of the step:
    the host work outside the named stages."""

    def __init__(self, device: torch.device):
        self.device, self.ms = device, defaultdict(list)
        self._step: dict[str, float] | None = None

    def sync(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @contextlib.contextmanager
    def stage(self, name: str):
        if name == "step":
            self._step = defaultdict(float)
        self.sync()
        t0 = time.perf_counter()
        yield
        self.sync()
        ms = 1e3 * (time.perf_counter() - t0)
        if name == "step":
            for k, v in self._step.items():
                self.ms[k].append(v)
            self.ms["other"].append(ms - sum(self._step.values()))
            self.ms["step"].append(ms)
            self._step = None
        elif self._step is not None:
            self._step[name] += ms
        else:
            self.ms[name].append(ms)

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            with self.stage(name):
                return fn(*args, **kwargs)
        return timed

    def table(self) -> dict[str, float]:
        return {k: statistics.median(v) for k, v in self.ms.items()}


class HostTimer:
    """Host seconds spent in the callables it wraps over a run, with no device synchronisation:
    what they cost the timed loop (their own waits for the device included)."""

    def __init__(self):
        self.seconds = 0.0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0
        return timed


def host_profile(step, steps: int, device: torch.device, top: int = 25, callers: int = 5) -> str:
    """Tables of ``steps`` calls of ``step()``: cProfile's functions by own time, the callers of
    the ``callers`` first of them, and warpsky's by cumulative time, then the torch ops by host
    time and the device time per step
    (torch.profiler); on CUDA then one more call with torch's sync debug mode on, which lists
    where that step waited for the device."""
    import cProfile
    import io
    import pstats

    from torch.autograd import DeviceType
    from torch.profiler import ProfilerActivity, profile

    out = io.StringIO()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(steps):
        step()
    StageClock(device).sync()
    prof.disable()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("tottime").print_stats(top)
    stats.print_callers(callers)  # who calls the few with the most time of their own (autograd's, torch's)
    stats.sort_stats("cumulative").print_stats("warpsky", top)  # which of our functions hold the host time
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    with profile(activities=activities) as tp:
        for _ in range(steps):
            step()
        StageClock(device).sync()
    averages = tp.key_averages()
    out.write(averages.table(sort_by="self_cpu_time_total", row_limit=top))
    if device.type == "cuda":
        out.write(averages.table(sort_by="self_device_time_total", row_limit=top))
        # the kernels' and copies' own rows (the ops that launch them repeat their time)
        device_ms = sum(e.self_device_time_total for e in averages if e.device_type != DeviceType.CPU) / 1e3 / steps
        out.write(f"\ndevice time per step (all kernels and copies): {device_ms:.2f} ms\n")
        out.write(device_waits(step))
    return out.getvalue()


def device_waits(step) -> str:
    """Where one call of ``step()`` synchronised with the CUDA device (torch's sync debug mode:
    a warning at each op that waits; Warp's launches do not), as lines "count file:line"."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            step()
            torch.cuda.synchronize()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    places = Counter(f"{Path(w.filename).name}:{w.lineno}" for w in caught if "synchroniz" in str(w.message))
    lines = "".join(f"  {n} {where}\n" for where, n in places.most_common())
    return f"device waits in one step: {sum(places.values())}\n{lines}"


def test_scores(model, scene, device: torch.device) -> dict[str, float]:
    """Mean test PSNR [dB] (full and NeRF-W half protocols) and SSIM (full) of ``model`` (a
    warpsky.model.SplatModel) on ``scene``'s test photos."""
    from warpsky.eval import evaluate_views
    from warpsky.metrics import summarize
    from warpsky.model import device_view

    views = [device_view(scene[i], device, masks=scene.has_masks) for i in scene.indices("test")]
    full = summarize(evaluate_views(model, views, scene.root))
    half = summarize(evaluate_views(model, views, scene.root, half=True))
    return {"psnr": full["psnr"], "psnr_half": half["psnr"], "ssim": full["ssim"]}


def peak_mb(device: torch.device) -> float:
    return torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else float("nan")


def reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


# ---------------------------------------------------------------------------------------- warpsky

def warpsky_trainer(scene_dir: Path, kind: str, args, device: torch.device, iterations: int | None = None):
    """A warpsky Trainer of the ``default`` preset at the benchmark's size and length (or its
    schedule scaled to ``iterations`` steps; None: the preset's own)."""
    from warpsky.config import as_baseline, preset, with_iterations
    from warpsky.run_folder import open_scene
    from warpsky.train.loop import Trainer

    cfg = preset("default")
    if iterations is not None:
        cfg = with_iterations(cfg, iterations)
    cfg = cfg.replace(max_side=args.max_side, seed=args.seed)
    if kind == "baseline":
        cfg = as_baseline(cfg)
    elif kind == "method-eager":
        cfg = cfg.replace(cuda_graphs=False)
    return Trainer(open_scene(scene_dir, cfg), cfg, device)


def driver_step(trainer) -> dict:
    """One training step as ``warpsky train`` takes it: the PSNR (about 12 ops a photo) measured
    only on the steps its driver logs."""
    from warpsky.train.driver import is_due

    t = trainer.cfg.train
    return trainer.train_step(psnr=is_due(t.log_every, trainer.step + 1, t.iterations))


def profile_warpsky(trainer, clock: StageClock, steps: int) -> None:
    """``steps`` training steps with each stage of Trainer.train_step timed (instance and
    module attributes wrapped for the duration, then restored)."""
    import warpsky.train.loop as loop

    saved = {"loss": loop.sky_aware_loss, "backward": torch.Tensor.backward, "adam": loop.step_adams}
    model = trainer.model
    model.view_appearance = clock.wrap("encoders (appearance)", model.view_appearance)
    model.render = clock.wrap("render (bake, rasterize, sky)", model.render)
    trainer.guard.probe = clock.wrap("guard", trainer.guard.probe)
    trainer.strategy.step_post_backward = clock.wrap("densification", trainer.strategy.step_post_backward)
    loop.sky_aware_loss = clock.wrap("loss", saved["loss"])
    torch.Tensor.backward = clock.wrap("backward", saved["backward"])
    loop.step_adams = clock.wrap("optimizers", saved["adam"])  # every optimizer of the step (its Adam.step calls too)
    try:
        for _ in range(steps):
            with clock.stage("step"):
                driver_step(trainer)
    finally:
        for name in ("view_appearance", "render"):
            delattr(model, name)
        del trainer.guard.probe, trainer.strategy.step_post_backward
        loop.sky_aware_loss, torch.Tensor.backward, loop.step_adams = saved["loss"], saved["backward"], saved["adam"]


def warm_up(scene_dir: Path, kind: str, args, device: torch.device, steps: int = 3) -> None:
    """``steps`` steps of a throwaway trainer of ``kind`` (the method's when it is among
    ``args.runs``, else the baseline's, which needs no masks): Warp compiles (or loads) every
    kernel the runs use, the SSIM of gsplat's loop included, and cuBLAS / cuDNN start, outside
    the timed loops. With
    gsplat among the runs, one gsplat rasterization of the trainer's Gaussians too: gsplat builds
    its CUDA extension at first use (112 s on an H100 on 2026-12-21, which fell inside gsplat's
    timed loop and gave it 3.4 it/s instead of about 130)."""
    trainer = warpsky_trainer(scene_dir, kind, args, device, total_steps(args))
    for _ in range(steps):
        driver_step(trainer)
    if "gsplat" in args.runs:
        from gsplat import rasterization

        from warpsky.model import sh_coefficients

        p, v = trainer.model.params, trainer.view(trainer.train_ids[0])
        with torch.no_grad():
            rasterization(p["means"], p["quats"], p["scales"].exp(), torch.sigmoid(p["opacities"]),
                          sh_coefficients(p, 3), v["viewmat"][None], v["K"][None], v["width"], v["height"],
                          sh_degree=3, packed=False)
    StageClock(device).sync()


def total_steps(args) -> int:
    """Steps a run takes: the timed, the profiled and the host-profiled ones, and one more."""
    return args.iterations + args.profile_steps + 2 * args.host_profile + 1


def run_warpsky(scene_dir: Path, kind: str, args, device: torch.device) -> dict:
    trainer = warpsky_trainer(scene_dir, kind, args, device, total_steps(args))
    reset_peak(device)
    clock, densify = StageClock(device), HostTimer()
    trainer.strategy.step_post_backward = densify.wrap(trainer.strategy.step_post_backward)
    clock.sync()
    t0 = time.perf_counter()
    for _ in range(args.iterations):
        driver_step(trainer)
    clock.sync()
    seconds = time.perf_counter() - t0
    del trainer.strategy.step_post_backward
    peak = peak_mb(device)
    profile_warpsky(trainer, clock, args.profile_steps)
    if args.host_profile:
        table = host_profile(lambda: driver_step(trainer), args.host_profile, device)
        print(f"host profile, warpsky {kind}:\n" + table, flush=True)
    scores = test_scores(trainer.model, trainer.scene, device) if args.eval else {}
    return dict(run=f"warpsky {kind}", seconds=seconds, its=args.iterations / seconds, peak=peak,
                densify_ms=1e3 * densify.seconds / args.iterations,
                gaussians=trainer.model.num_gaussians, stages=clock.table(), scores=scores,
                graphs=sorted(trainer.graphs))


# ----------------------------------------------------------------------------------------- gsplat

def gsplat_resets_opacities(strategy_type) -> bool:
    """Whether ``strategy_type`` (gsplat's DefaultStrategy class) clamps the opacities at a step
    of its reset schedule: one Gaussian of opacity 0.5, no refine due, step = reset_every, on the
    CPU. gsplat 1.5.3's does not (module doc)."""
    params = torch.nn.ParameterDict({
        "means": torch.zeros(1, 3), "quats": torch.tensor([[1.0, 0.0, 0.0, 0.0]]), "scales": torch.zeros(1, 3),
        "opacities": torch.zeros(1), "sh0": torch.zeros(1, 1, 3), "shN": torch.zeros(1, 15, 3)})
    optimizers = {k: torch.optim.Adam([v], lr=0.0) for k, v in params.items()}
    strategy = strategy_type(verbose=False, refine_start_iter=10, refine_stop_iter=10, refine_every=3, reset_every=2)
    state = strategy.initialize_state(scene_scale=1.0)
    means2d = torch.zeros(1, 1, 2, requires_grad=True)
    means2d.grad = torch.zeros(1, 1, 2)
    info = {"width": 8, "height": 8, "n_cameras": 1, "radii": torch.ones(1, 1, 2), "gaussian_ids": None,
            "means2d": means2d}
    strategy.step_post_backward(params, optimizers, state, 2, info, packed=False)
    return bool(torch.sigmoid(params["opacities"]).max() < 0.5)


def run_gsplat(scene_dir: Path, args, device: torch.device) -> dict:
    """gsplat's plain 3DGS loop (module doc) over warpsky's scene loading and initial Gaussians."""
    from gsplat import DefaultStrategy, rasterization
    from gsplat.strategy.ops import reset_opa

    from warpsky.losses import masked_dssim
    from warpsky.model import sh_coefficients
    from warpsky.train.gaussians import exponential_lr, init_gaussians

    trainer = warpsky_trainer(scene_dir, "baseline", args, device, total_steps(args))  # scene, views, initial Gaussians
    ids, extent = trainer.train_ids, trainer.extent
    params = torch.nn.ParameterDict(init_gaussians(trainer.scene.points.to(device), trainer.scene.colors, 3, 0.1, None))
    t = trainer.cfg.train
    lrs = {"means": t.lr_means * extent, "quats": t.lr_quats, "scales": t.lr_scales, "opacities": t.lr_opacities,
           "sh0": t.lr_sh0, "shN": t.lr_shN}
    # fused on CUDA, as warpsky's (warpsky.train.gaussians.make_optimizers)
    optimizers = {k: torch.optim.Adam([params[k]], lr=lr, eps=1e-15, fused=True) for k, lr in lrs.items()}
    # the schedule of warpsky's runs (the default preset's scaled to the run's length, as
    # warpsky train --iterations and gsplat's own trainer scale it)
    strategy = DefaultStrategy(verbose=False, refine_start_iter=t.refine_start, refine_stop_iter=t.refine_stop,
                               refine_every=t.refine_every, reset_every=t.reset_every)
    strategy.check_sanity(params, optimizers)
    state = strategy.initialize_state(scene_scale=extent)
    skips_reset = not gsplat_resets_opacities(DefaultStrategy)
    if skips_reset:
        print("gsplat's DefaultStrategy skips its opacity reset (gsplat 1.5.3's condition): the loop applies it",
              flush=True)
    views = [trainer.view(i) for i in ids]
    generator = torch.Generator().manual_seed(args.seed)
    ones = None
    total = total_steps(args)

    def densify(i: int, info: dict) -> None:
        strategy.step_post_backward(params, optimizers, state, i, info, packed=False)
        if skips_reset and 0 < i < strategy.refine_stop_iter and i % strategy.reset_every == 0:
            reset_opa(params, optimizers, state, value=strategy.prune_opa * 2.0)

    timer = HostTimer()
    timed_densify = timer.wrap(densify)  # the unprofiled steps' (the timed run's) densification

    def step(i: int, clock: StageClock | None):
        nonlocal ones
        stage = clock.stage if clock is not None else (lambda name: contextlib.nullcontext())
        v = views[int(torch.randint(len(views), (1,), generator=generator))]
        degree = min(3, i // t.sh_degree_interval)
        with stage("render (bake, rasterize, sky)"):
            rgb, alpha, info = rasterization(
                params["means"], params["quats"], params["scales"].exp(), torch.sigmoid(params["opacities"]),
                sh_coefficients(params, degree), v["viewmat"][None], v["K"][None], v["width"], v["height"],
                sh_degree=degree, near_plane=trainer.model.near_plane, packed=False)
        strategy.step_pre_backward(params, optimizers, state, i, info)
        with stage("loss"):
            pred = rgb[0]
            if ones is None or ones.shape[:2] != pred.shape[:2]:
                ones = torch.ones_like(pred[..., :1])
            loss = 0.8 * (pred - v["image"]).abs().mean() + 0.2 * masked_dssim(pred, v["image"], ones, 11)
        with stage("backward"):
            loss.backward()
        with stage("optimizers"):
            optimizers["means"].param_groups[0]["lr"] = exponential_lr(t.lr_means, t.lr_means_final, i, total) * extent
            for opt in optimizers.values():
                opt.step()
                opt.zero_grad(set_to_none=True)
        with stage("densification"):
            (densify if clock is not None else timed_densify)(i, info)

    reset_peak(device)
    clock = StageClock(device)
    clock.sync()
    t0 = time.perf_counter()
    for i in range(args.iterations):
        step(i, None)
    clock.sync()
    seconds = time.perf_counter() - t0
    peak = peak_mb(device)
    for i in range(args.iterations, args.iterations + args.profile_steps):
        with clock.stage("step"):
            step(i, clock)
    if args.host_profile:
        steps = iter(range(args.iterations + args.profile_steps, total))
        print("host profile, gsplat:\n" + host_profile(lambda: step(next(steps), None), args.host_profile, device),
              flush=True)
    scores = {}
    if args.eval:
        from warpsky.model import SplatModel

        plain = SplatModel(dict(params), None, sh_degree=3, near_plane=trainer.model.near_plane)
        scores = test_scores(plain, trainer.scene, device)
    return dict(run="gsplat plain 3DGS", seconds=seconds, its=args.iterations / seconds, peak=peak,
                densify_ms=1e3 * timer.seconds / args.iterations,
                gaussians=params["means"].shape[0], stages=clock.table(), scores=scores)


def count_warpsky(scene_dir: Path, kind: str, args, device: torch.device, warm: int = 2) -> str:
    """The op table of ``args.count_ops`` unlogged steps of a warpsky run (module doc:
    ``--count-ops``, ``--count-at``) after ``warm`` uncounted ones."""
    trainer = warpsky_trainer(scene_dir, kind, args, device)
    for _ in range(warm):
        trainer.train_step()
    if args.count_at is not None:
        trainer.step = args.count_at
    return count_ops(lambda: trainer.train_step(psnr=False), args.count_ops)


# ------------------------------------------------------------------------------------------ report

def run_each(kinds: list[str], run_one: Callable[[str], dict]) -> tuple[list[dict], dict[str, str]]:
    """(rows, failures): ``run_one(kind)``'s row for each of ``kinds`` in order, and for a run
    that raises a RuntimeError (a CUDA error, a refused capture, an optimiser's refusal) its
    message by kind in place of a row, printed as it happens; the runs after it still run, so
    that one broken run leaves the call's other figures (the H200 call of 2026-12-25, 14:33 UTC,
    lost gsplat's and the baseline's to the method's error)."""
    rows, failures = [], {}
    for kind in kinds:
        try:
            rows.append(run_one(kind))
        except RuntimeError as e:
            failures[kind] = f"{type(e).__name__}: {e}"
            print(f"{kind}: failed, {failures[kind]}", flush=True)
    return rows, failures


def report(rows: list[dict], header: str, failures: dict[str, str] | None = None) -> str:
    """The markdown of a call's runs (``rows``) and where each failed (``failures``, by run)."""
    lines = [f"### training speed, {header}", "",
             "| run | steps | seconds | it/s | densification, host ms a step | peak device MB | Gaussians at the end "
             "| test PSNR full / half | test SSIM |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        peak = "-" if math.isnan(r["peak"]) else f"{r['peak']:.0f}"
        sc = r["scores"]
        quality = (f"{sc['psnr']:.2f} / {sc['psnr_half']:.2f} | {sc['ssim']:.3f}") if sc else "- | -"
        lines.append(f"| {r['run']} | {r['steps']:,} | {r['seconds']:.1f} | {r['its']:.1f} | {r['densify_ms']:.2f} "
                     f"| {peak} | {r['gaussians']:,} | {quality} |")
    stages = [k for k in dict.fromkeys(k for r in rows for k in r["stages"]) if k not in ("other", "step")]
    lines += ["", "Median ms per stage of the profiled steps (synchronised after each stage; a stage's calls "
              "within a step add up; other: the step's host work outside the stages):", "",
              "| stage | " + " | ".join(r["run"] for r in rows) + " |", "|---|" + "---|" * len(rows)]
    for k in [*stages, "other", "step"]:
        lines.append(f"| {k} | " + " | ".join(f"{r['stages'][k]:.2f}" if k in r["stages"] else "-" for r in rows) + " |")
    if failures:
        lines += ["", "Failed runs (no figures):", ""] + [f"- {kind}: {why}" for kind, why in failures.items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", type=Path, help="a prepared scene folder (warpsky prepare / warpsky synth)")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--max-side", type=int, default=626, help="long side of the training photos [px]")
    ap.add_argument("--iterations", type=int, default=7000, help="timed steps per run")
    ap.add_argument("--profile-steps", type=int, default=100, help="steps with per-stage timing after the timed ones")
    ap.add_argument("--host-profile", type=int, default=0, metavar="N",
                    help="after the profiled steps, N steps under cProfile and N under torch.profiler (printed)")
    ap.add_argument("--count-ops", type=int, default=0, metavar="N",
                    help="time nothing: count the torch ops and Warp launches of N steps per warpsky function")
    ap.add_argument("--count-at", type=int, metavar="S", help="--count-ops: count steps S, S+1, ... (default 2)")
    ap.add_argument("--eval", action="store_true", help="score each run on the scene's test photos at the end")
    ap.add_argument("--runs", nargs="+", choices=RUNS, default=list(DEFAULT_RUNS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--no-append", action="store_true", help="print only")
    args = ap.parse_args()
    device = torch.device(args.device)
    if "gsplat" in args.runs and device.type != "cuda":
        ap.error("gsplat runs on CUDA only: pass --runs baseline method on the CPU")
    header = (f"{machine_line(device)}; scene {args.scene.name}, long side {args.max_side} px, "
              f"{args.iterations:,} steps, seed {args.seed}")
    print(header, flush=True)
    if args.count_ops:
        for kind in (k for k in args.runs if k != "gsplat"):
            print(f"op count, warpsky {kind}:\n" + count_warpsky(args.scene, kind, args, device), flush=True)
        return
    warm = "method" if any(k.startswith("method") for k in args.runs) else "baseline"
    try:
        warm_up(args.scene, warm, args, device)
    except RuntimeError as e:
        if warm == "baseline":
            raise
        print(f"the method's warm-up failed ({e}); warming up with the baseline", flush=True)
        warm_up(args.scene, "baseline", args, device)

    def run_one(kind: str) -> dict:
        try:
            row = run_gsplat(args.scene, args, device) if kind == "gsplat" else run_warpsky(args.scene, kind, args, device)
        finally:
            if device.type == "cuda":
                torch.cuda.empty_cache()
        row["steps"] = args.iterations
        print(f"{row['run']}: {row['its']:.1f} it/s, {row['seconds']:.1f} s, peak {row['peak']:.0f} MB, "
              f"{row['gaussians']:,} Gaussians; stages " + ", ".join(f"{k} {v:.2f} ms" for k, v in row["stages"].items())
              + (f"; CUDA graphs: {', '.join(row['graphs']) or 'none'}" if "graphs" in row else ""), flush=True)
        return row

    rows, failures = run_each(args.runs, run_one)
    text = report(rows, header, failures)
    print(text)
    if not args.no_append:
        with open(args.output, "a") as f:
            f.write("\n" + text)
        print(f"appended to {args.output}")
    if failures:
        sys.exit(f"{len(failures)} of {len(args.runs)} runs failed: {', '.join(failures)}")


if __name__ == "__main__":
    main()
