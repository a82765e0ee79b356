"""Image metrics: PSNR, SSIM, LPIPS (when its weights are on disk), and their means over views.

Images are [H,W,3] in [0,1]. PSNR in dB over all pixels and channels (or a mask's pixels);
SSIM: kornia, 11-tap Gaussian window (sigma 1.5), mean over the image; LPIPS: the ``lpips``
package (AlexNet), only when the package and torchvision's AlexNet weights are already on disk
(nothing is downloaded).
"""

from __future__ import annotations

import math

from collections.abc import Callable
from pathlib import Path

import torch
from kornia.metrics import ssim as _ssim_map

#: a metric of (prediction, target) images [H,W,3] in [0,1].
Metric = Callable[[torch.Tensor, torch.Tensor], float]

#: torchvision's AlexNet weights that ``lpips.LPIPS(net="alex")`` loads, in torch's hub cache.
ALEXNET_WEIGHTS = "alexnet-owt-7be5be79.pth"


def psnr_tensor(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """PSNR [dB] of images [..., 3] in [0,1] (over the nonzero pixels of ``mask`` [...] when
    given; NaN for an empty mask) as a 0-d tensor on their device, with no host sync (the
    training step reads it back with its other terms)."""
    err = (pred.detach() - target).square().mean(-1)
    if mask is None:
        mse = err.mean()
    else:
        keep = mask.bool().to(err.dtype)
        mse = (err * keep).sum() / keep.sum()
    return -10.0 * torch.log10(mse.clamp_min(1e-10))


def psnr(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """:func:`psnr_tensor` as a Python float."""
    return float(psnr_tensor(pred, target, mask))


def ssim(pred: torch.Tensor, target: torch.Tensor) -> float:
    """Mean SSIM of two images [H,W,3] in [0,1] (kornia, 11-tap Gaussian window)."""
    to_bchw = lambda x: x.detach().permute(2, 0, 1)[None].float()  # noqa: E731
    return float(_ssim_map(to_bchw(pred), to_bchw(target), 11, max_val=1.0).mean())


def lpips_of(net: torch.nn.Module) -> Metric:
    """The metric of an LPIPS network ``net`` (called on two [1,3,H,W] images in [-1,1], as
    ``lpips.LPIPS`` expects, returning a one-element distance), without autograd."""

    def metric(pred: torch.Tensor, target: torch.Tensor) -> float:
        to_nchw = lambda x: x.detach().permute(2, 0, 1)[None] * 2 - 1  # noqa: E731
        with torch.no_grad():
            return float(net(to_nchw(pred), to_nchw(target)))

    return metric


def lpips_metric(device: torch.device) -> tuple[Metric | None, str]:
    """(LPIPS-AlexNet metric on ``device``, "") when the ``lpips`` package and the AlexNet weights
    are on disk, else (None, why not). Never downloads."""
    try:
        import lpips
    except ImportError:
        return None, "LPIPS unavailable: the lpips package is not installed (pip install 'warpsky[lpips]')"
    weights = Path(torch.hub.get_dir()) / "checkpoints" / ALEXNET_WEIGHTS
    if not weights.is_file():
        return None, f"LPIPS unavailable: torchvision's AlexNet weights are not on disk ({weights})"
    return lpips_of(lpips.LPIPS(net="alex", verbose=False).to(device).eval()), ""


def summarize(rows: list[dict]) -> dict:
    """Means of ``psnr``, ``ssim`` and ``lpips`` (None when any row lacks it) over ``rows``, and
    of each ``regions`` entry (:func:`warpsky.diagnostics.error_split`) over the rows where it is
    a number (NaN: an empty region), when the rows have regions."""
    mean = lambda k: sum(r[k] for r in rows) / len(rows) if rows and all(r[k] is not None for r in rows) else None  # noqa: E731
    out = {"psnr": mean("psnr"), "ssim": mean("ssim"), "lpips": mean("lpips")}
    if rows and all(r.get("regions") for r in rows):
        out["regions"] = {}
        for key in rows[0]["regions"]:
            values = [r["regions"][key] for r in rows if not math.isnan(r["regions"].get(key, math.nan))]
            out["regions"][key] = sum(values) / len(values) if values else None
    return out
