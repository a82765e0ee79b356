"""The run folder and its checkpoints.

Layout of ``RUN_DIR``::

    config.json          {"version": RUN_VERSION, "scene": path, "preset": name, "device": ...,
                          "train": ..., "model": ..., "loss": ...}
    metrics.jsonl        one JSON object a line: training rows and evaluation rows ("eval")
    checkpoints/last.pt  the latest checkpoint (Trainer.state_dict() + version + config)
    previews/            step_NNNNNN.png (render | photo) and sky_NNNNNN.png (predicted cubemap)
    eval.json, eval.md   written by `warpsky eval`

Checkpoints and config.json are written atomically (temporary file beside the target, then
``os.replace``): a failed or interrupted write leaves the previous file as it was.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from warpsky.atomic import atomic_target

from .config import RUN_VERSION, RunConfig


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

    def create(self, scene: str | os.PathLike, cfg: RunConfig, preset: str, device: str) -> None:
        """Start a new run: refuse a folder that already holds a run, write config.json."""
        if self.config_path.exists():
            raise RunFolderError(f"{self.root} already holds a run ({self.config_path}); pass --resume to continue "
                                 "it or choose another folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self.write_config(scene, cfg, preset, device)

    def write_config(self, scene: str | os.PathLike, cfg: RunConfig, preset: str, device: str) -> None:
        meta = {"version": RUN_VERSION, "scene": str(Path(scene).resolve()), "preset": preset, "device": device}
        with atomic_target(self.config_path) as tmp:
            Path(tmp).write_text(json.dumps({**meta, **cfg.to_dict()}, indent=2, sort_keys=True) + "\n")

    def read_config(self) -> tuple[dict, RunConfig]:
        """(meta: version, scene, preset, device; the RunConfig) of this run."""
        if not self.config_path.is_file():
            raise RunFolderError(f"{self.root} is not a warpsky run folder: {self.config_path} is missing")
        try:
            data = json.loads(self.config_path.read_text())
        except json.JSONDecodeError as exc:
            raise RunFolderError(f"{self.config_path} is not valid JSON: {exc}") from None
        _check_version(data.get("version"), self.config_path)
        meta = {k: data.pop(k, None) for k in ("version", "scene", "preset", "device")}
        try:
            return meta, RunConfig.from_dict(data)
        except ValueError as exc:
            raise RunFolderError(f"{self.config_path}: {exc}") from None

    def log(self, row: dict) -> None:
        """Append one JSON line to metrics.jsonl."""
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")


def save_checkpoint(path: str | os.PathLike, state: dict, cfg: RunConfig) -> None:
    """Write ``state`` (Trainer.state_dict()) with the version and config to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(path) as tmp:
        torch.save({"version": RUN_VERSION, "config": cfg.to_dict(), **state}, tmp)


def load_checkpoint(path: str | os.PathLike, cfg: RunConfig | None = None) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (tensors on the CPU); with ``cfg``,
    refuse one whose model or loss configuration differs (its tensors would not fit)."""
    path = Path(path)
    if not path.is_file():
        raise RunFolderError(f"no checkpoint at {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or "params" not in state:
        raise RunFolderError(f"{path} is not a warpsky checkpoint")
    _check_version(state.get("version"), path)
    if cfg is not None:
        saved = RunConfig.from_dict(state["config"])
        if (saved.model, saved.loss, saved.train.baseline) != (cfg.model, cfg.loss, cfg.train.baseline):
            raise RunFolderError(f"{path} was written with another model/loss configuration than config.json")
    return state


def _check_version(version, path: Path) -> None:
    if version != RUN_VERSION:
        raise RunFolderError(f"{path} was written by another version of warpsky (run format {version!r}, "
                             f"this warpsky reads {RUN_VERSION}); train a new run")
