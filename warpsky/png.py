"""Writing images: float [H,W,3] in [0,1] to 8-bit PNG, atomically (temporary name, rename)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .atomic import atomic_target


def to_uint8(img: torch.Tensor | np.ndarray) -> np.ndarray:
    """[H,W,3] or [H,W] float in [0,1] (clipped) -> uint8 array, rounded; uint8 passes as is."""
    if isinstance(img, torch.Tensor):
        img = img.detach().cpu().numpy()
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    return (np.clip(img.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(path: str | os.PathLike, img: torch.Tensor | np.ndarray | Image.Image) -> Path:
    """Write ``img`` (a PIL image, uint8 [H,W(,3)], or float [H,W(,3)] in [0,1]) to ``path`` as
    PNG; a reader never sees a half-written file."""
    path = Path(path)
    image = img if isinstance(img, Image.Image) else Image.fromarray(to_uint8(img))
    with atomic_target(path) as tmp:
        image.save(tmp, format="PNG", optimize=True)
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
