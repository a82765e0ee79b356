"""RGB images in OpenEXR files, linear light, through the official ``OpenEXR`` bindings.

Images are float32 ``[H, W, 3]``, row 0 at the top. On disk the channels are ``R``, ``G``, ``B``
as 32-bit float (default, bit-exact) or 16-bit half (``half=True``), ZIP compressed, scanline.
Other channels (``A``, ``Z``, ...) in files being read are ignored.
"""

from __future__ import annotations

import os

import numpy as np
import OpenEXR

from warpsky.atomic import atomic_target

RGB = ("R", "G", "B")
#: largest finite half float.
HALF_MAX = 65504.0


def read_exr_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read the R, G, B channels of an EXR as float32 ``[H, W, 3]``.

    ValueError naming the file if it cannot be read, lacks one of R, G, B, or holds
    channels of different sizes (subsampled channels).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such EXR file")
    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            channels = {name: ch.pixels for name, ch in f.channels().items()}
    except RuntimeError as e:
        raise ValueError(f"{path}: not a readable OpenEXR file ({e})") from e
    missing = [c for c in RGB if c not in channels]
    if missing:
        raise ValueError(f"{path}: missing EXR channel(s) {', '.join(missing)}; found {sorted(channels)}")
    shapes = {channels[c].shape for c in RGB}
    if len(shapes) != 1:
        raise ValueError(f"{path}: R, G, B channels have different sizes {sorted(shapes)}")
    return np.stack([channels[c] for c in RGB], axis=-1).astype(np.float32)


def write_exr_rgb(path: str | os.PathLike, image: np.ndarray, half: bool = False) -> None:
    """Write float ``[H, W, 3]`` as an RGB EXR (float32 or, with ``half``, float16 channels), atomically."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{os.fspath(path)}: an RGB image must have shape [H, W, 3], got {list(image.shape)}")
    if half and image.size and np.nanmax(image) > HALF_MAX:
        raise ValueError(f"{os.fspath(path)}: values up to {np.nanmax(image):g} overflow half floats (max {HALF_MAX})")
    dtype = np.float16 if half else np.float32
    channels = {c: np.ascontiguousarray(image[..., i], dtype=dtype) for i, c in enumerate(RGB)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_target(path) as tmp, OpenEXR.File(header, channels) as f:
        f.write(tmp)
