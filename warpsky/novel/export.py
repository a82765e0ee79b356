"""Exports of one appearance: the predicted sky cubemap (EXR) and the baked Gaussians (3DGS PLY,
.splat or .spz, by the file's suffix)."""

from __future__ import annotations

import os

from warpsky.model import SplatModel
from warpsky.models import Appearance
from warpsky.ply import write_ply
from warpsky.skyio import srgb_to_linear, write_cubemap
from warpsky.splat import write_splat
from warpsky.spz import write_spz


def export_sky(appearance: Appearance | None, path: str | os.PathLike, layout: str = "cross") -> None:
    """Write the appearance's sky cubemap to ``path`` as linear-light EXR (the model's values are
    the photos' sRGB-encoded ones, so they are decoded first)."""
    if appearance is None or appearance.sky_cubemap is None:
        raise ValueError("this run has no sky module (a baseline or no_sky_module run): there is no sky to export")
    write_cubemap(path, srgb_to_linear(appearance.sky_cubemap[0].float().cpu().numpy()), layout=layout)


#: the writer of each Gaussian file suffix (lower case).
GAUSSIAN_WRITERS = {".ply": write_ply, ".splat": write_splat, ".spz": write_spz}


def gaussian_writer(path: str | os.PathLike):
    """The writer of ``path``'s suffix (GAUSSIAN_WRITERS); ValueError naming the path and the
    suffixes known for another one."""
    writer = GAUSSIAN_WRITERS.get(os.path.splitext(os.fspath(path))[1].lower())
    if writer is None:
        raise ValueError(f"{path}: the suffix picks the format; use {', '.join(GAUSSIAN_WRITERS)}")
    return writer


def export_gaussians(model: SplatModel, appearance: Appearance | None, path: str | os.PathLike) -> int:
    """Write the Gaussians with ``appearance`` baked in as the format of ``path``'s suffix
    (:func:`gaussian_writer`: standard 3DGS PLY, .splat, .spz); returns their number."""
    writer = gaussian_writer(path)
    b = model.bake(appearance)
    writer(path, *(t.cpu().numpy() for t in (b.means, b.quats, b.scales, b.opacities, b.sh)))
    return int(b.means.shape[0])
