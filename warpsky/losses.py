"""Loss terms of the sky-aware method and their weighted sum (weights in ``warpsky.config.LossConfig``).

Images are [..., H, W, 3] (the rasteriser's layout), linear RGB in [0, 1]; masks are
[..., H, W] or [..., H, W, 1], bool or float weights in [0, 1]. Masked means divide by the mask's
sum (times the channels) and are 0 when the mask is empty.
"""

from __future__ import annotations

import functools

import torch
from kornia.metrics import ssim as kornia_ssim

from warpsky.config import LossConfig
from warpsky.ops.cubemap import padded_rings
from warpsky.ops.pixel_losses import PixelLosses, pixel_losses
from warpsky.ops.ssim import ssim_map
from warpsky.ops.tv import check_cubemaps, cube_tv, ring_tv_torch


def masked_dssim(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, window: int = 11) -> torch.Tensor:
    """1 - mean SSIM over the pixels (and channels) where ``mask`` [..., H, W] or [..., H, W, 1]
    (bool, or float weights in [0, 1]) is set, of ``pred`` against ``target`` [..., H, W, 3]
    (float32), differentiable w.r.t. ``pred``; 0 for an empty mask.

    Before the SSIM windows run, unmasked pixels of ``pred`` are replaced by ``target``, so
    transient pixels add no error (and get no gradient) even in windows that straddle the mask
    edge (:func:`warpsky.ops.pixel_losses.pixel_losses` makes that image). SSIM: Gaussian window
    of ``window`` taps (sigma 1.5), data range 1, reflect padding, eps 0 (the constants c1, c2
    keep the ratio finite), so identical images give 0; see :func:`_dssim` for the devices.
    """
    if mask.shape != pred.shape[:-1] and mask.shape != pred.shape[:-1] + (1,):
        raise ValueError(f"mask must be {tuple(pred.shape[:-1])} or with a trailing 1, got {tuple(mask.shape)}")
    return _dssim(pixel_losses(pred, target, 1.0 - mask.to(torch.float32)), target, window)


def _dssim(pixels: PixelLosses, target: torch.Tensor, window: int) -> torch.Tensor:
    """1 - the mean SSIM of ``pixels.filled`` against ``target`` [..., H, W, 3] weighted by
    ``pixels.keep``, over ``pixels.keep_weight``. On CUDA the fused Warp kernels of
    :func:`warpsky.ops.ssim.ssim_map` (2 launches forward and backward instead of kornia's
    dozens, in a step bound by launches); on the CPU kornia's map, the same to float32 rounding
    (tests/test_ssim.py) and 7x faster there (oneDNN's separable convolutions against a
    single-threaded Warp kernel: 0.13 against 0.95 s forward+backward at 406 x 626, 2026-12-17)."""
    filled, w = pixels.filled, pixels.keep
    if filled.is_cuda:
        ssim = ssim_map(filled, target.float(), window)  # [..., H, W, 3]
    else:
        h, wd = filled.shape[-3:-1]
        to_bchw = lambda x: x.reshape(-1, h, wd, x.shape[-1]).permute(0, 3, 1, 2)  # noqa: E731
        ssim = kornia_ssim(to_bchw(filled), to_bchw(target), window, max_val=1.0, eps=0.0)  # [B, 3, H, W]
        w = to_bchw(w)
    return 1.0 - (w * ssim).sum() / pixels.keep_weight


def photometric_loss(pred: torch.Tensor, target: torch.Tensor, transient_mask: torch.Tensor | None,
                     config: LossConfig | None = None) -> torch.Tensor:
    """The photometric part of :func:`sky_aware_loss` alone, [] float32: lambda1 L1 + lambda2
    (1 - SSIM) of ``pred`` [..., H, W, 3] (float32, differentiable) against the photo ``target``,
    the pixels of ``transient_mask`` [..., H, W] left out (with ``LossConfig.pseudo_masks``; else
    every pixel counts and the mask may be None). The same terms as training's, from the same
    kernels, without the opacity terms: what a test-time fit of a photo's appearance codes
    (:mod:`warpsky.appearance_fit`) minimises."""
    cfg = config or LossConfig()
    pixels = pixel_losses(pred, target, transient_mask, mask_transient=cfg.pseudo_masks)
    return cfg.lambda_l1 * pixels.l1 + cfg.lambda_ssim * _dssim(pixels, target, cfg.ssim_window)


def total_variation(cubemap: torch.Tensor, seamless: bool = True) -> torch.Tensor:
    """TV of a cubemap [..., 6, C, L, L]: mean squared difference of horizontally adjacent
    texels plus that of vertically adjacent texels.

    With ``seamless`` the pairs across the 12 face edges count too (each from both faces), via
    the one-texel border of :func:`~warpsky.ops.cubemap.padded_rings` (:func:`_seamless_tv`);
    without it, only pairs inside faces.
    """
    check_cubemaps(cubemap)
    if seamless:
        return _seamless_tv(cubemap)
    dx = cubemap[..., :, 1:] - cubemap[..., :, :-1]
    dy = cubemap[..., 1:, :] - cubemap[..., :-1, :]
    zero = cubemap.new_zeros(())
    return (dx.square().mean() if dx.numel() else zero) + (dy.square().mean() if dy.numel() else zero)


def _seamless_tv(cubemap: torch.Tensor) -> torch.Tensor:
    """:func:`total_variation` with the seams, [] in ``cubemap``'s dtype: the squared
    differences of the TV pairs of the padded faces [M, L+2, L+2] (M = B 6 C; pairs inside each
    face and across its edges, :mod:`warpsky.ops.tv`), each direction's mean over its M L (L+1)
    pairs. float32 (training's) through the Warp kernels (which read the border from the
    cubemap itself), other dtypes through the torch twin on the padded faces."""
    L = cubemap.shape[-1]
    pairs = cubemap[..., 0, 0].numel() * L * (L + 1)  # M L (L+1), M = B 6 C
    if cubemap.dtype == torch.float32:
        return cube_tv(cubemap, 1.0 / pairs)
    return ring_tv_torch(padded_rings(cubemap).reshape(-1, L + 2, L + 2)) / pairs


def mutual_distillation(l_s: torch.Tensor, l_b: torch.Tensor) -> torch.Tensor:
    """L_md = mean |l_s - l_b| (both embeddings receive gradients)."""
    if l_s.shape != l_b.shape:
        raise ValueError(f"l_s and l_b must have one shape, got {tuple(l_s.shape)} and {tuple(l_b.shape)}")
    return (l_s - l_b).abs().mean()


def sky_aware_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    alpha: torch.Tensor,
    transient_mask: torch.Tensor,
    sky_mask: torch.Tensor,
    l_s: torch.Tensor,
    l_b: torch.Tensor,
    implicit_cubemap: torch.Tensor | None,
    config: LossConfig | None = None,
    *,
    sky_module: bool = True,
    sky_level: torch.Tensor | None = None,
    tv: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """All terms and ``"total"`` = lambda1 L1 + lambda2 (1 - SSIM) + lambda3 L_o (+ lambda_opaque
    times its static half, ``LossConfig.opaque_static``) + lambda4 TV + lambda5 L_md for one
    composed image ``pred`` [H, W, 3] against the photo ``target``.

    ``transient_mask`` marks pixels to ignore (people, cars: neither sky nor static); ``alpha`` is
    the accumulated Gaussian opacity [H, W, 1]; ``implicit_cubemap`` is T_sky [6, C, L, L], None
    without one (then no TV). ``sky_module=False`` (Gaussians model the sky) drops L_o.
    ``sky_level`` [B]: the appearance's sky level error (``Appearance.sky_level``; None without
    the sky colour match), its mean weighted by ``lambda_sky_level`` (term ``level``). ``tv``
    []: the TV of ``implicit_cubemap`` computed already (``Appearance.sky_tv``), used as it is.
    Switched-off terms are absent from the dict. The inputs that only switched-off terms read may
    be None (the plain baseline has no masks and no embeddings).
    """
    cfg = config or LossConfig()
    pixels = pixel_losses(pred, target, transient_mask, alpha if sky_module else None, sky_mask if sky_module else None,
                          mask_transient=cfg.pseudo_masks, static_term=cfg.opaque_static, eps=cfg.opacity_eps)
    terms = {"l1": pixels.l1, "dssim": _dssim(pixels, target, cfg.ssim_window)}
    weights = {"l1": cfg.lambda_l1, "dssim": cfg.lambda_ssim}
    if sky_module:
        terms["opacity"] = pixels.sky_opacity
        weights["opacity"] = cfg.lambda_opacity
        if cfg.opaque_static:
            terms["opaque"] = pixels.static_opacity
            weights["opaque"] = cfg.lambda_opaque
    if cfg.tv and implicit_cubemap is not None:
        terms["tv"] = tv if tv is not None else total_variation(implicit_cubemap)
        weights["tv"] = cfg.lambda_tv
    if sky_level is not None and cfg.lambda_sky_level > 0:
        # one photo (training's case): its value itself, no reduction forward and backward
        terms["level"] = sky_level.reshape(()) if sky_level.numel() == 1 else sky_level.mean()
        weights["level"] = cfg.lambda_sky_level
    if cfg.mutual_distillation:
        terms["md"] = mutual_distillation(l_s, l_b)
        weights["md"] = cfg.lambda_md
    values = torch.stack([terms[k] for k in weights])
    terms["total"] = values @ _weights_on(tuple(weights.values()), values.device, values.dtype)
    return terms


@functools.lru_cache(maxsize=32)
def _weights_on(weights: tuple[float, ...], device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """The terms' weights [K] on ``device``, made once per weights (no copy to the device a step:
    the total is one product of the stacked terms with them, 2 launches forward and 1 backward
    instead of 2 K and K)."""
    return torch.tensor(weights, dtype=dtype, device=device)
