"""The run folder written by ``warpsky train``, its checkpoints, and opening a run for inference.

Layout of ``RUN_DIR``::

    config.json          {"version": RUN_VERSION, "scene": path, "preset": name, "device": ...,
                          "train": ..., "model": ..., "loss": ...}
    metrics.jsonl        one JSON object a line: training rows and evaluation rows ("eval");
                         a resumed run first drops the rows after its checkpoint's step
    checkpoints/last.pt  the latest checkpoint: version, config, "model" (SplatModel.state_dict())
                         and the trainer's state (step, optimizers, strategy, RNG, guard)
    previews/            step_NNNNNN.png (render | photo) and sky_NNNNNN.png (predicted cubemap)
    eval.json, eval.md   written by `warpsky eval`

Checkpoints and config.json are written atomically (temporary file beside the target, then
``os.replace``): a failed or interrupted write leaves the previous file as it was.

Run format 1 (before :class:`~warpsky.model.SplatModel`) is still read: its checkpoints keep the
Gaussians (``params``) and the networks (``model``) at the top level and hold neither the active
SH degree (it follows from the step) nor the near plane (it follows from the scene).

:func:`warpsky.model.open_run` and :func:`warpsky.model.open_model` open a run for evaluation,
rendering and export.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from warpsky.atomic import atomic_target, write_text
from warpsky.config import RunConfig
from warpsky.data.scene import Scene, SceneError

#: version of the run folder format (config.json, checkpoints) that this warpsky writes.
RUN_VERSION = 2
#: the versions it reads (module doc).
READABLE_VERSIONS = (1, 2)
#: the keys of config.json beside the RunConfig's sections.
META_KEYS = ("version", "scene", "preset", "device")


class RunFolderError(ValueError):
    """A run folder is missing, incomplete or from another version (the message names the file)."""


class RunDir:
    """Paths and files of one run folder (see the module doc)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.config_path = self.root / "config.json"
        self.metrics_path = self.root / "metrics.jsonl"
        self.checkpoint_path = self.root / "checkpoints" / "last.pt"
        self.previews = self.root / "previews"

    def refuse_existing(self) -> None:
        """Raise RunFolderError when this folder already holds a run."""
        if self.config_path.exists():
            raise RunFolderError(f"{self.root} already holds a run ({self.config_path}); pass --resume to continue "
                                 "it or choose another folder")

    def create(self, scene: str | os.PathLike, cfg: RunConfig, preset: str, device: str) -> None:
        """Start a new run: refuse a folder that already holds a run, write config.json."""
        self.refuse_existing()
        self.root.mkdir(parents=True, exist_ok=True)
        self.write_config(scene, cfg, preset, device)

    @contextmanager
    def creating(self, scene: str | os.PathLike, cfg: RunConfig, preset: str, device: str) -> Iterator[None]:
        """Start a new run around the block that prepares it (opening the scene, which may write
        ``undistorted/`` here, building the trainer): refuse a folder that already holds a run
        before the block, write config.json after it. When the block fails, whatever it wrote
        here is removed (the folder too, when it did not exist before), so that a refused run
        leaves nothing behind."""
        self.refuse_existing()
        existed = self.root.exists()
        before = set(self.root.iterdir()) if existed else set()
        try:
            yield
        except BaseException:
            if not existed:
                shutil.rmtree(self.root, ignore_errors=True)
            elif self.root.is_dir():
                for path in set(self.root.iterdir()) - before:
                    shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
            raise
        self.create(scene, cfg, preset, device)

    def write_config(self, scene: str | os.PathLike, cfg: RunConfig, preset: str, device: str) -> None:
        meta = {"version": RUN_VERSION, "scene": str(Path(scene).resolve()), "preset": preset, "device": device}
        with atomic_target(self.config_path) as tmp:
            Path(tmp).write_text(json.dumps({**meta, **cfg.to_dict()}, indent=2, sort_keys=True) + "\n")

    def read_config(self) -> tuple[dict, RunConfig]:
        """(meta: version, scene, preset, device; the RunConfig) of this run."""
        if not self.config_path.is_file():
            raise RunFolderError(f"{self.root} is not a warpsky run folder: {self.config_path} is missing")
        meta, cfg = read_config_file(self.config_path)
        _check_version(meta["version"], self.config_path)
        return meta, cfg

    def open_scene(self, meta: dict, cfg: RunConfig) -> Scene:
        """The scene that this run's config.json names (``meta`` of :meth:`read_config`), at the
        size and split of ``cfg``, undistorted into this folder where it needs to be;
        RunFolderError naming config.json when that scene folder is gone."""
        scene = Path(meta["scene"])
        if not scene.is_dir():
            raise RunFolderError(f"scene folder {scene}, which {self.config_path} names, does not exist (moved or "
                                 "deleted?): put it back, or set \"scene\" in that file to where it is now")
        return open_scene(scene, cfg, self.root / "undistorted")

    def log(self, row: dict) -> None:
        """Append one JSON line to metrics.jsonl."""
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def trim_metrics(self, step: int) -> None:
        """Keep the rows of metrics.jsonl up to ``step`` (a resumed run's checkpoint), so that the
        steps it trains again are not logged twice; a line cut short by a killed process goes
        too. The file is rewritten (atomically) only when a line goes."""
        if not self.metrics_path.is_file():
            return
        lines = self.metrics_path.read_text(encoding="utf-8").splitlines()
        kept = []
        for line in lines:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] <= step:
                kept.append(line)
        if len(kept) < len(lines):
            write_text(self.metrics_path, "".join(f"{line}\n" for line in kept))


def read_config_file(path: str | os.PathLike) -> tuple[dict, RunConfig]:
    """(meta, RunConfig) of a config.json: a run's (meta: :data:`META_KEYS`; keys it lacks
    because it predates them take the value that reproduces it, warpsky.config.ADDED_SINCE_RUNS)
    or one written by hand with only some of ``train``, ``model``, ``loss`` (meta values None;
    absent keys take :class:`RunConfig`'s defaults). A run folder stands for its config.json.
    Errors name the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "config.json"
    if not path.is_file():
        raise RunFolderError(f"configuration file {path} does not exist")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RunFolderError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path} must hold a JSON object, it holds {type(data).__name__}")
    if "version" in data:
        _check_version(data["version"], path)
    meta = {k: data.pop(k, None) for k in META_KEYS}
    try:
        return meta, RunConfig.from_dict(data, written_by_run=meta["version"] is not None)
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None


def open_scene(scene_dir: str | os.PathLike, cfg: RunConfig, undistort_cache: str | os.PathLike | None = None) -> Scene:
    """Load a scene folder at the run's image size and split (clear errors for a missing folder)."""
    root = Path(scene_dir)
    if not root.is_dir():
        raise SceneError(f"scene folder {root} does not exist")
    t = cfg.train
    return Scene.load(root, downscale=t.downscale if t.downscale != 1 else None, max_side=t.max_side or None,
                      split=t.test_every or None, undistort_cache=undistort_cache)


def save_checkpoint(path: str | os.PathLike, state: dict, cfg: RunConfig) -> None:
    """Write ``state`` (Trainer.state_dict()) with the version and config to ``path`` atomically."""
    path = Path(path)
    with atomic_target(path) as tmp:
        torch.save({"version": RUN_VERSION, "config": cfg.to_dict(), **state}, tmp)


#: what torch.load raises for a cut-short, corrupted or foreign file (seen with truncations and
#: random bytes: a zip error as RuntimeError or OSError, EOFError, KeyError, UnicodeDecodeError,
#: UnpicklingError).
DAMAGED_FILE_ERRORS = (EOFError, OSError, RuntimeError, KeyError, ValueError, pickle.UnpicklingError)


def read_torch_file(path: Path, what: str) -> object:
    """``torch.load`` of ``path`` (tensors on the CPU, weights only); a truncated, damaged or
    foreign file raises RunFolderError naming ``path`` and ``what`` it should have been, whichever
    of :data:`DAMAGED_FILE_ERRORS` torch raised for it (other errors, MemoryError say, pass)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except DAMAGED_FILE_ERRORS as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RunFolderError(f"{path} cannot be read as a {what}: truncated, damaged or not written by "
                             f"warpsky ({reason})") from None


def load_checkpoint(path: str | os.PathLike, cfg: RunConfig | None = None) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (tensors on the CPU; a format 1
    checkpoint in the current layout, its ``model`` lacking ``near_plane``: None); with ``cfg``,
    refuse one whose model or loss configuration differs (its tensors would not fit)."""
    path = Path(path)
    if not path.is_file():
        raise RunFolderError(f"no checkpoint at {path}")
    state = read_torch_file(path, "warpsky checkpoint")
    if not isinstance(state, dict) or "config" not in state or ("params" not in state and "model" not in state):
        raise RunFolderError(f"{path} is not a warpsky checkpoint")
    _check_version(state.get("version"), path)
    try:
        saved = RunConfig.from_dict(state["config"], written_by_run=True)
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None
    if cfg is not None and (saved.model, saved.loss, saved.train.baseline) != (cfg.model, cfg.loss, cfg.train.baseline):
        raise RunFolderError(f"{path} was written with another model/loss configuration than config.json")
    if state["version"] == 1:
        state["model"] = {"params": state.pop("params"), "networks": state.pop("model"),
                          "sh_degree": saved.train.sh_degree_at(int(state["step"])), "near_plane": None}
    return state


def _check_version(version, path: Path) -> None:
    if version not in READABLE_VERSIONS:
        raise RunFolderError(f"{path} was written by another version of warpsky (run format {version!r}, "
                             f"this warpsky reads {', '.join(map(str, READABLE_VERSIONS))}); train a new run")
