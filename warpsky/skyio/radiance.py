"""Reading Radiance RGBE (``.hdr``) images, as many HDRI libraries ship panoramas.

Supported: the ``32-bit_rle_rgbe`` format, the usual ``-Y H +X W`` orientation (row 0 at the
top), flat scanlines and the run-length encoded ("new RLE") scanlines. A pixel ``(r, g, b, e)``
decodes to ``(r, g, b) * 2 ** (e - 136)`` (zero when ``e == 0``), linear light, float32.
"""

from __future__ import annotations

import os

import numpy as np


def read_hdr(path: str | os.PathLike) -> np.ndarray:
    """Read a Radiance ``.hdr`` as linear float32 ``[H, W, 3]``; ValueError naming the file if malformed."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        magic = f.readline()
        if not magic.startswith((b"#?RADIANCE", b"#?RGBE")):
            raise ValueError(f"{path}: not a Radiance HDR file (no '#?RADIANCE' line)")
        for line in iter(f.readline, b""):
            line = line.strip()
            if not line:
                break
            if line.startswith(b"FORMAT=") and line != b"FORMAT=32-bit_rle_rgbe":
                raise ValueError(f"{path}: unsupported Radiance format {line.decode(errors='replace')!r}")
        words = f.readline().split()
        if len(words) != 4 or words[0] != b"-Y" or words[2] != b"+X" or not (words[1].isdigit() and words[3].isdigit()):
            raise ValueError(f"{path}: unsupported Radiance resolution line {b' '.join(words)!r}; expected '-Y H +X W'")
        height, width = int(words[1]), int(words[3])
        data = f.read()
    rgbe = _decode_scanlines(np.frombuffer(data, np.uint8), height, width, path)
    scale = np.where(rgbe[..., 3] > 0, np.ldexp(1.0, rgbe[..., 3].astype(np.int32) - 136), 0.0)
    return (rgbe[..., :3] * scale[..., None]).astype(np.float32)


def _decode_scanlines(data: np.ndarray, height: int, width: int, path: str) -> np.ndarray:
    """RGBE bytes ``[H, W, 4]`` from flat or new-RLE scanline data."""
    rgbe = np.empty((height, width, 4), np.uint8)
    pos = 0
    for row in range(height):
        head = data[pos : pos + 4]
        if len(head) < 4:
            raise ValueError(f"{path}: Radiance data truncated at scanline {row} of {height}")
        if not (head[0] == 2 and head[1] == 2 and (int(head[2]) << 8 | head[3]) == width and 8 <= width < 32768):
            flat = data[pos : pos + 4 * width]
            if len(flat) < 4 * width:
                raise ValueError(f"{path}: Radiance data truncated at scanline {row} of {height}")
            rgbe[row] = flat.reshape(width, 4)
            pos += 4 * width
            continue
        pos += 4
        for channel in range(4):
            col = 0
            while col < width:
                if pos >= len(data):
                    raise ValueError(f"{path}: Radiance data truncated at scanline {row} of {height}")
                count = int(data[pos])
                run = count > 128
                count = count - 128 if run else count
                if count == 0 or col + count > width or pos + (2 if run else 1 + count) > len(data):
                    raise ValueError(f"{path}: bad run-length data at scanline {row}")
                rgbe[row, col : col + count, channel] = data[pos + 1] if run else data[pos + 1 : pos + 1 + count]
                pos += 2 if run else 1 + count
                col += count
    return rgbe
