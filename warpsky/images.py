"""Writing images: float [H,W,3] in [0,1] to 8-bit PNG, atomically (temporary name, rename)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .atomic import atomic_target


def to_uint8(img: torch.Tensor | np.ndarray) -> np.ndarray:
    """[H,W,3] or [H,W] float in [0,1] (clipped) -> uint8 array, rounded."""
    if isinstance(img, torch.Tensor):
        img = img.detach().float().cpu().numpy()
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path: str | os.PathLike, img: torch.Tensor | np.ndarray) -> Path:
    """Write ``img`` ([H,W,3] or [H,W], float in [0,1]) to ``path`` as PNG; a reader never sees
    a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_target(path) as tmp:
        Image.fromarray(to_uint8(img)).save(tmp, format="PNG")
    return path


def contact_sheet(images: list[torch.Tensor], columns: int) -> torch.Tensor:
    """Tile equally sized [H,W,3] images row-major into one [rows*H, columns*W, 3] image."""
    h, w, c = images[0].shape
    rows = -(-len(images) // columns)
    sheet = torch.zeros(rows * h, columns * w, c)
    for i, img in enumerate(images):
        r, col = divmod(i, columns)
        sheet[r * h:(r + 1) * h, col * w:(col + 1) * w] = img.detach().cpu()
    return sheet
