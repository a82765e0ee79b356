"""sRGB <-> linear light, the exact IEC 61966-2-1 piecewise transfer curve.

Cubemaps and panoramas are kept in linear light everywhere in warpsky (EXR and HDR files are
linear by definition). The sRGB curve is applied only at 8-bit boundaries: PNG previews written
by :func:`warpsky.skyio.files.write_preview_png` and PNG/JPEG skies read as 8-bit sRGB.

    linear -> sRGB:  12.92 * x                    for x <= 0.0031308
                     1.055 * x ** (1 / 2.4) - 0.055 otherwise
    sRGB -> linear:  v / 12.92                    for v <= 0.04045
                     ((v + 0.055) / 1.055) ** 2.4   otherwise

Inputs are clipped to [0, 1] first (sRGB encodes only that range; tone-map HDR values before).
"""

from __future__ import annotations

import numpy as np

#: linear value where the curve changes from the straight segment to the power law.
LINEAR_KNEE = 0.0031308
#: the same point on the sRGB-encoded side (12.92 * LINEAR_KNEE, rounded as the standard does).
SRGB_KNEE = 0.04045


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Encode linear light in [0, 1] (any shape) as sRGB values in [0, 1], float32."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    out = np.where(x <= LINEAR_KNEE, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return out.astype(np.float32)


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """Decode sRGB values in [0, 1] (any shape) to linear light in [0, 1], float32."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0)
    out = np.where(v <= SRGB_KNEE, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))
    return out.astype(np.float32)
