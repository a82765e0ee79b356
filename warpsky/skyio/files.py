"""Sky files: cubemaps and equirectangular panoramas on disk, and PNG previews.

Cubemap data is stored as EXR in linear light (:mod:`warpsky.skyio.exr`) in one of three layouts
(:mod:`warpsky.skyio.layouts`): ``"cross"`` (4L x 3L), ``"strip"`` (6L x L), or ``"faces"``, six
L x L files named from a base path ``dir/sky.exr`` as ``dir/sky_px.exr``, ``sky_nx``, ``sky_py``,
``sky_ny``, ``sky_pz``, ``sky_nz`` (+X, -X, +Y, -Y, +Z, -Z). Radiance ``.hdr`` files and 8-bit
sRGB PNGs are read too (PNGs decoded to linear) so that a preview or a hand-painted sky can be loaded; they are written only as
tone-mapped previews. Every write goes to a temporary file first and is then renamed into place.
"""

from __future__ import annotations

import os

import numpy as np
from PIL import Image

from warpsky.atomic import atomic_target
from warpsky.skyio.color import linear_to_srgb, srgb_to_linear
from warpsky.skyio.layouts import (
    FACE_SUFFIXES,
    check_cubemap,
    check_texels,
    detect_layout,
    from_layout,
    to_layout,
)
from warpsky.skyio.exr import read_exr_rgb, write_exr_rgb
from warpsky.skyio.radiance import read_hdr

LAYOUTS = ("cross", "strip", "faces")
TONEMAPS = ("clip", "reinhard")


def face_paths(path: str | os.PathLike) -> list[str]:
    """The six file names of a ``"faces"`` cubemap with base path ``path``, in face order."""
    stem, ext = os.path.splitext(os.fspath(path))
    return [f"{stem}_{suffix}{ext}" for suffix in FACE_SUFFIXES]


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Linear-light float32 ``[H, W, 3]`` from an ``.exr``, a Radiance ``.hdr`` or an 8-bit sRGB ``.png``.

    ValueError naming the file for other formats, unreadable files and NaN/Inf/negative values.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".exr":
        image = read_exr_rgb(path)
    elif ext == ".hdr":
        image = read_hdr(path)
    elif ext == ".png":
        try:
            with Image.open(path) as im:
                if im.mode not in ("RGB", "RGBA"):
                    raise ValueError(f"{path}: expected an 8-bit RGB or RGBA PNG, got mode {im.mode}")
                image = srgb_to_linear(np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0)
        except FileNotFoundError:
            raise
        except OSError as e:
            raise ValueError(f"{path}: not a readable PNG ({e})") from e
    else:
        raise ValueError(f"{path}: unsupported sky image format {ext!r} (use .exr or .hdr, or .png for sRGB)")
    check_texels(image, path)
    return image


def read_cubemap(path: str | os.PathLike, layout: str | None = None) -> np.ndarray:
    """Read a cubemap as float32 ``[6, 3, L, L]`` in linear light.

    ``layout`` is "cross", "strip" or "faces"; ``None`` detects it: an existing file is a cross
    or a strip by its aspect ratio, a missing one whose six face files exist is "faces".
    ValueError naming the file on a wrong size, missing channels, non-square faces, NaN/Inf or
    negative texels.
    """
    path = os.fspath(path)
    if layout is None:
        layout = "faces" if not os.path.exists(path) and all(map(os.path.exists, face_paths(path))) else None
    if layout == "faces":
        faces = []
        for name in face_paths(path):
            face = read_image(name)
            if face.shape[0] != face.shape[1]:
                raise ValueError(f"{name}: a cube face must be square, got {face.shape[1]}x{face.shape[0]}")
            if faces and face.shape[0] != faces[0].shape[1]:
                raise ValueError(f"{name}: face is {face.shape[0]}x{face.shape[0]}, the +X face is {faces[0].shape[1]}x{faces[0].shape[1]}")
            faces.append(face.transpose(2, 0, 1))
        return np.ascontiguousarray(np.stack(faces), dtype=np.float32)
    if layout not in (None, *LAYOUTS):
        raise ValueError(f"{path}: unknown cubemap layout {layout!r}; expected one of {LAYOUTS}")
    image = read_image(path)
    if layout is None:
        layout = detect_layout(image.shape[1], image.shape[0], path)
    return from_layout(image, layout, path)


def check_cubemap_path(path: str | os.PathLike) -> str:
    """``path`` as a string when :func:`write_cubemap` can write it (it ends in ``.exr``), else
    ValueError naming it."""
    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() != ".exr":
        raise ValueError(f"{path}: cubemap data is written as .exr; name a .exr file (a PNG to look at: "
                         "`warpsky render`, or write_preview_png)")
    return path


def write_cubemap(path: str | os.PathLike, cube: np.ndarray, layout: str = "cross", half: bool = False) -> None:
    """Write a linear-light cubemap ``[6, 3, L, L]`` as EXR in ``layout`` (see module doc).

    Channels are float32 (bit-exact round trip) or, with ``half``, float16. ``path`` must end in
    ``.exr``; for "faces" it is the base name of the six files.
    """
    path = check_cubemap_path(path)
    cube = check_cubemap(cube, path)
    if layout == "faces":
        for name, face in zip(face_paths(path), cube):
            write_exr_rgb(name, face.transpose(1, 2, 0), half=half)
    elif layout in LAYOUTS:
        write_exr_rgb(path, to_layout(cube, layout), half=half)
    else:
        raise ValueError(f"{path}: unknown cubemap layout {layout!r}; expected one of {LAYOUTS}")


def read_equirect(path: str | os.PathLike) -> np.ndarray:
    """Read an equirectangular panorama (.exr, Radiance .hdr, or sRGB .png) as float32 ``[H, 2H, 3]``, linear light."""
    path = os.fspath(path)
    image = read_image(path)
    if image.shape[1] != 2 * image.shape[0]:
        raise ValueError(f"{path}: an equirectangular panorama must be 2:1, got {image.shape[1]}x{image.shape[0]}")
    return image


def tonemap(x: np.ndarray, exposure: float = 1.0, operator: str = "reinhard") -> np.ndarray:
    """Map linear HDR values to display-linear [0, 1]: ``exposure * x``, then clip or ``y / (1 + y)``."""
    y = exposure * np.asarray(x, dtype=np.float64)
    if operator == "clip":
        return np.clip(y, 0.0, 1.0)
    if operator == "reinhard":
        return y / (1.0 + y)
    raise ValueError(f"unknown tone map {operator!r}; expected one of {TONEMAPS}")


def write_preview_png(
    path: str | os.PathLike,
    cube: np.ndarray,
    layout: str = "cross",
    exposure: float = 1.0,
    operator: str = "reinhard",
) -> None:
    """Write a cubemap ``[6, 3, L, L]`` as an 8-bit sRGB PNG to look at (cross or strip layout).

    Texels are tone-mapped (:func:`tonemap`), sRGB-encoded and rounded; empty cross cells are black.
    """
    path = os.fspath(path)
    if layout not in ("cross", "strip"):
        raise ValueError(f"{path}: a preview is a 'cross' or 'strip' image, not {layout!r}")
    image = to_layout(check_cubemap(cube, path), layout)
    pixels = np.round(linear_to_srgb(tonemap(image, exposure, operator)) * 255.0).astype(np.uint8)
    with atomic_target(path) as tmp:
        Image.fromarray(pixels).save(tmp, format="PNG")
