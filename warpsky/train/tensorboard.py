"""TensorBoard logging of a run (``warpsky train --tensorboard``; the ``tensorboard`` extra).

Event files go to ``RUN_DIR/tensorboard/`` (``tensorboard --logdir RUN_DIR/tensorboard``):

- ``train/<key>`` scalars: every number of each metrics.jsonl training row (the loss terms
  ``l1``, ``dssim``, ``opacity``, ``tv``, ``md`` and ``total``, ``psnr`` [dB], ``gaussians``, the
  strategy's counts, ``train_seconds``) at its step;
- the numbers of each evaluation row under their keys: ``eval/psnr``, ``eval/ssim`` (the test
  photos' means; ``eval/lpips`` when computed, ``eval/regions/sky`` ... per region),
  ``eval_train/...`` (the training views scored alike) and ``eval/gap`` (their PSNR difference);
- ``preview/<name>`` images: the preview PNGs (``step``: render | photo; ``sky``: the predicted
  cubemap) as written to ``previews/``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image


def scalars(row: dict, section: str) -> dict[str, float]:
    """The numbers of ``row`` by tag: top-level ones as ``section/key``, those of a nested dict
    as ``key/inner`` (deeper ones joined alike); None, strings, lists and ``step`` are left out."""
    out = {}
    for key, value in row.items():
        if isinstance(value, dict):
            out.update({f"{key}/{k}": v for k, v in scalars(value, "").items()})
        elif key != "step" and isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"{section}/{key}" if section else key] = float(value)
    return out


class TensorBoardLog:
    """Mirrors a run's metrics rows and previews into TensorBoard event files in ``folder``.

    ``writer``: anything with ``add_scalar(tag, value, step)``, ``add_image(tag, hwc_uint8,
    step, dataformats="HWC")``, ``flush()`` and ``close()``; by default a
    ``torch.utils.tensorboard.SummaryWriter`` on ``folder`` (ImportError saying which extra to
    install when the tensorboard package is missing). ``purge_step``: for a resumed run, the first
    step it trains again (its checkpoint's + 1); TensorBoard hides the events of the earlier
    session from that step on."""

    def __init__(self, folder: str | os.PathLike, writer=None, purge_step: int | None = None):
        if writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise ImportError("--tensorboard needs the tensorboard package: pip install 'warpsky[tensorboard]'") from None
            writer = SummaryWriter(log_dir=str(folder), purge_step=purge_step)
        self.writer = writer

    def row(self, row: dict) -> None:
        """One metrics.jsonl row at its step (:func:`scalars`): a training row's numbers under
        ``train/``, an evaluation row's (``{"step", "eval": {...}, "eval_train": {...}, "gap"}``)
        under their keys, its own top-level numbers under ``eval/``."""
        for tag, value in scalars(row, "eval" if "eval" in row else "train").items():
            self.writer.add_scalar(tag, value, row["step"])

    def previews(self, step: int, paths: list[Path]) -> None:
        """The preview PNGs ``paths`` (``<name>_NNNNNN.png``) as ``preview/<name>`` images."""
        for path in paths:
            with Image.open(path) as im:
                image = np.asarray(im.convert("RGB"))
            self.writer.add_image(f"preview/{Path(path).stem.rsplit('_', 1)[0]}", image, step, dataformats="HWC")

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
