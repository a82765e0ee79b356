"""A whole training run: run folder, progress bar, periodic evaluation, previews, checkpoints,
``--resume`` and a clean stop on Ctrl-C or SIGTERM (the first finishes the current step, writes a
checkpoint and returns; a second one interrupts at once; SIGTERM on a single process only, see
:func:`stop_signals`).

Started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) it is one process of a
data-parallel run (:mod:`warpsky.train.distributed`): every process trains, rank 0 alone writes
the run folder (config, metrics, previews, evaluations, checkpoints), and a Ctrl-C on any process
stops all of them after the same step."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import torch
from tqdm import tqdm

from warpsky.config import RunConfig
from warpsky.eval import evaluate_views
from warpsky.metrics import summarize
from warpsky.png import save_png
from warpsky.run_folder import RunDir, RunFolderError, load_checkpoint, open_scene, save_checkpoint
from warpsky.signals import signal_handler
from warpsky.skyio.color import srgb_to_linear
from warpsky.skyio.files import write_preview_png

from .distributed import World, world_from_env
from .loop import Trainer
from .tensorboard import TensorBoardLog


@torch.no_grad()
def write_previews(trainer: Trainer, folder: Path) -> list[Path]:
    """previews/step_NNNNNN.png: render | photo of the first test view (else the first training
    view); previews/sky_NNNNNN.png: its predicted sky cubemap (cross layout), when there is one.
    Returns the paths written."""
    ids = trainer.scene.indices("test") or trainer.train_ids
    v = trainer.view(ids[0])
    app = trainer.model.view_appearance(v, colour_match=True)
    image = trainer.model.render(v, app)["image"].clamp(0, 1)
    paths = [folder / f"step_{trainer.step:06d}.png"]
    save_png(paths[0], torch.cat([image, v["image"]], dim=1))
    if app is not None and app.sky_cubemap is not None:
        paths.append(folder / f"sky_{trainer.step:06d}.png")
        write_sky_png(paths[1], app.sky_cubemap[0])
    return paths


#: training views scored beside the test views at each evaluation (the train-test gap).
GAP_VIEWS = 5


def held_out_and_fitted(trainer: Trainer, test_ids: list[int], train_ids: list[int]) -> dict:
    """``eval``: the summary (:func:`warpsky.metrics.summarize`) of the test views, ``eval_train``:
    that of the training views ``train_ids`` under the same protocol (appearance from the view's
    own photo), and ``gap`` = their PSNR difference [dB]: how much of the fit carries over to
    photos the model has not seen."""
    def score(ids):  # training photos with their learnt pose corrections, when the run refines them
        return summarize(evaluate_views(trainer.model, map(trainer.posed_view, ids), trainer.scene.root))

    held_out, fitted = score(test_ids), score(train_ids)
    return {"eval": held_out, "eval_train": fitted, "gap": fitted["psnr"] - held_out["psnr"]}


def write_sky_png(path: str | os.PathLike, cubemap: torch.Tensor) -> None:
    """A predicted cubemap [6,3,L,L] as a cross-layout PNG. The model's colours are the photos'
    8-bit (sRGB-encoded) values, and the preview writer sRGB-encodes linear light, so they are
    decoded first: the PNG shows the sky as the photos do."""
    write_preview_png(path, srgb_to_linear(cubemap.detach().float().cpu().numpy()), operator="clip")


class _StopFlag:
    """Handlers of ``signals``: the first asks the loop to stop after the current step (the
    checkpoint is written), a second one interrupts at once (KeyboardInterrupt). Off the main
    thread the signals keep their handlers."""

    def __init__(self, signals: tuple[int, ...]):
        self.requested = False
        self._handlers = signal_handler(self._handle, *signals)

    def __enter__(self):
        self._handlers.__enter__()
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        return self._handlers.__exit__(*exc)


def stop_signals(world: World) -> tuple[int, ...]:
    """The signals that stop a run cleanly: Ctrl-C (SIGINT), and for a single process SIGTERM too
    (``kill``, a batch scheduler's notice before it ends a job). Under torchrun SIGTERM keeps its
    default: torchrun sends it to the other processes when one fails, and they must end then, not
    wait in the next step's all-reduce for the process that is gone."""
    return (signal.SIGINT,) if world.size > 1 else (signal.SIGINT, signal.SIGTERM)


def train(scene_dir: str | os.PathLike | None, run_dir: str | os.PathLike, cfg: RunConfig | None = None,
          preset: str = "custom", device: str = "cpu", resume: bool = False, iterations: int | None = None,
          progress: bool = True, tensorboard: bool = False) -> tuple[Trainer, bool]:
    """Train a new run (``cfg`` into the new folder ``run_dir``) or, with ``resume``, continue the
    run in ``run_dir`` from its last checkpoint (its config.json; ``iterations`` may extend it).
    A new run's folder gets its config.json only once the scene and the trainer are ready; when
    they fail, nothing is left behind (:meth:`RunDir.creating`). ``tensorboard``: also log to
    ``run_dir/tensorboard`` (:mod:`warpsky.train.tensorboard`). Returns the trainer and whether
    Ctrl-C (or SIGTERM, :func:`stop_signals`) stopped it early. Under ``torchrun``: this process's part of a distributed run (module
    doc; ``device`` cuda becomes cuda:LOCAL_RANK); rank 0 alone writes."""
    world, device = world_from_env(device)
    with contextlib.closing(world):  # the process group goes before the interpreter does
        run = RunDir(run_dir)
        if not world.is_main:
            world.barrier()  # rank 0 prepares the run folder (and the scene's caches) first
        trainer, board = _open_trainer(run, scene_dir, cfg, preset, device, resume, iterations, world,
                                       tensorboard and world.is_main)
        if world.is_main:
            world.barrier()
        try:
            return _train_loop(trainer, run, trainer.cfg, progress, board)
        except BaseException as exc:
            if world.size > 1:
                exc.add_note(f"(in training process {world.rank} of {world.size}; torchrun stops the others)")
            raise
        finally:
            if board is not None:
                board.close()


def _open_trainer(run: RunDir, scene_dir: str | os.PathLike | None, cfg: RunConfig | None, preset: str, device: str,
                  resume: bool, iterations: int | None, world: World,
                  tensorboard: bool) -> tuple[Trainer, TensorBoardLog | None]:
    """The run's Trainer, restored from its checkpoint when resuming, and its TensorBoard log
    when asked for; rank 0 writes config.json (a new run's, once both are ready, or the new
    total of a resumed one)."""
    def board(purge_step: int | None = None) -> TensorBoardLog | None:
        return TensorBoardLog(run.root / "tensorboard", purge_step=purge_step) if tensorboard else None

    if resume:
        meta, cfg = run.read_config()
        if scene_dir is not None and Path(scene_dir).resolve() != Path(meta["scene"]):
            raise RunFolderError(f"{run.root} was trained on {meta['scene']}, not {Path(scene_dir).resolve()}")
        scene_dir, preset = meta["scene"], meta["preset"]
        if iterations is not None:
            cfg = cfg.replace(iterations=iterations)
            if world.is_main:
                run.write_config(scene_dir, cfg, preset, device)
        trainer = Trainer(run.open_scene(meta, cfg), cfg, device, world)
        trainer.load_state_dict(load_checkpoint(run.checkpoint_path, cfg))
        if world.is_main:
            run.trim_metrics(trainer.step)
        return trainer, board(trainer.step + 1)  # the first step it trains again
    if cfg is None or scene_dir is None:
        raise ValueError("a new run needs a scene folder and a configuration")
    if iterations is not None:
        cfg = cfg.replace(iterations=iterations)
    world.share(cfg.train.batch_size)  # fail on a bad batch before creating the run
    with run.creating(scene_dir, cfg, preset, device) if world.is_main else contextlib.nullcontext():
        return Trainer(open_scene(scene_dir, cfg, run.root / "undistorted"), cfg, device, world), board()


def is_due(every: int, step: int, iterations: int) -> bool:
    """Whether what runs every ``every`` steps (0: never) of a run of ``iterations`` steps runs
    after step ``step`` (and after the last): logs, evaluations, previews, checkpoints."""
    return bool(every) and (step % every == 0 or step == iterations)


def _train_loop(trainer: Trainer, run: RunDir, cfg: RunConfig, progress: bool,
                board: TensorBoardLog | None) -> tuple[Trainer, bool]:
    """Steps until ``cfg.train.iterations`` or a Ctrl-C (on any process); rank 0 logs (to
    metrics.jsonl and ``board``), evaluates, writes previews and checkpoints."""
    world, main = trainer.world, trainer.world.is_main
    t = cfg.train
    test_ids = trainer.scene.indices("test")
    gap_ids = trainer.train_ids[:: max(1, len(trainer.train_ids) // GAP_VIEWS)][:GAP_VIEWS]

    def log(row: dict) -> None:
        run.log(row)
        if board is not None:
            board.row(row)

    def due(every: int, step: int) -> bool:
        return is_due(every, step, t.iterations)

    cuda = trainer.device.type == "cuda"

    def add_step_time(t0: float, wait: bool) -> None:
        """Add the time since ``t0`` to train_seconds; with ``wait``, once the device has finished
        the work queued. Waiting only where train_seconds is read (logs, evaluations, previews,
        checkpoints, the end) lets the host prepare the next step while the device still runs this
        one's optimizer steps; every step waits for the device anyway (the binning's count, the
        guard's read back), so the device time not waited for lands in the next step's interval and
        the sum stays whole."""
        if wait and cuda:
            torch.cuda.synchronize(trainer.device)
        trainer.train_seconds += time.perf_counter() - t0

    bar = tqdm(total=t.iterations, initial=trainer.step, desc="training", unit="it", disable=not (progress and main))
    stopped = False
    # the bar shows the PSNR of the last step that measured it: this process's first step, then
    # the logged ones (every 10th when nothing is logged); the others leave its ops out
    shown_psnr, bar_every = None, t.log_every or 10
    with _StopFlag(stop_signals(world)) as stop:
        while trainer.step < t.iterations and not stopped:
            t0 = time.perf_counter()
            row = trainer.train_step(psnr=shown_psnr is None or due(bar_every, trainer.step + 1))
            add_step_time(t0, wait=any(due(every, trainer.step) for every in (t.log_every, t.eval_every,
                                                                              t.preview_every, t.checkpoint_every)))
            shown_psnr = row.get("psnr", shown_psnr)
            bar.update(1)
            bar.set_postfix(loss=f"{row['total']:.4f}", psnr=f"{shown_psnr:.2f}", gaussians=row["gaussians"])
            stopped = world.any(stop.requested, trainer.device)  # every process stops after the same step
            if not main:
                continue
            if due(t.log_every, trainer.step):
                log({"step": trainer.step, **row, "train_seconds": trainer.train_seconds})
            if due(t.eval_every, trainer.step) and test_ids:
                log({"step": trainer.step, **held_out_and_fitted(trainer, test_ids, gap_ids)})
            if due(t.preview_every, trainer.step):
                paths = write_previews(trainer, run.previews)
                if board is not None:
                    board.previews(trainer.step, paths)
            if due(t.checkpoint_every, trainer.step):
                save_checkpoint(run.checkpoint_path, trainer.state_dict(), cfg)
        add_step_time(time.perf_counter(), wait=True)  # the last step's device work
        if main:
            save_checkpoint(run.checkpoint_path, trainer.state_dict(), cfg)
    bar.close()
    return trainer, stopped
