"""Loss terms of the sky-aware method and their weighted sum (weights in ``warpsky.config.LossConfig``).

Images are [..., H, W, 3] (the rasteriser's layout), linear RGB in [0, 1]; masks are
[..., H, W] or [..., H, W, 1], bool or float weights in [0, 1]. Masked means divide by the mask's
sum (times the channels) and are 0 when the mask is empty.
"""

from __future__ import annotations

import torch
from kornia.metrics import ssim as kornia_ssim

from warpsky.config import LossConfig
from warpsky.ops.cubemap import pad_cubemap
from warpsky.ops.ssim import ssim_map


def _mask(mask: torch.Tensor, image: torch.Tensor, name: str) -> torch.Tensor:
    """``mask`` as float weights [..., H, W, 1] matching ``image`` [..., H, W, C]."""
    if mask.shape == image.shape[:-1]:
        mask = mask.unsqueeze(-1)
    if mask.shape != image.shape[:-1] + (1,):
        raise ValueError(f"{name} must be {tuple(image.shape[:-1])} or with a trailing 1, got {tuple(mask.shape)}")
    return mask.to(image.dtype)


def _check_images(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.shape != target.shape or pred.ndim < 3 or pred.shape[-1] != 3:
        raise ValueError(f"pred and target must both be [..., H, W, 3], got {tuple(pred.shape)} and {tuple(target.shape)}")


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean |pred - target| over the pixels (and channels) where ``mask`` is set."""
    _check_images(pred, target)
    w = _mask(mask, pred, "mask")
    return (w * (pred - target).abs()).sum() / (w.sum() * pred.shape[-1]).clamp_min(1e-12)


def masked_dssim(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, window: int = 11) -> torch.Tensor:
    """1 - mean SSIM over the masked pixels.

    Before the SSIM windows run, unmasked pixels of ``pred`` are replaced by ``target``, so
    transient pixels add no error (and get no gradient) even in windows that straddle the mask
    edge. SSIM: Gaussian window of ``window`` taps (sigma 1.5), data range 1, reflect padding, eps
    0 (the constants c1, c2 keep the ratio finite), so identical images give 0. On CUDA the fused
    Warp kernels of :func:`warpsky.ops.ssim.ssim_map` (2 launches forward and backward instead of
    kornia's dozens, in a step bound by launches); on the CPU kornia's map, the same to float32
    rounding (tests/test_ssim.py) and 7x faster there (oneDNN's separable convolutions against a
    single-threaded Warp kernel: 0.13 against 0.95 s forward+backward at 406 x 626, 2026-12-17).
    """
    _check_images(pred, target)
    w = _mask(mask, pred, "mask")
    filled = w * pred + (1.0 - w) * target
    if filled.is_cuda:
        ssim = ssim_map(filled.float(), target.float(), window)  # [..., H, W, 3]
    else:
        h, wd = pred.shape[-3:-1]
        to_bchw = lambda x: x.reshape(-1, h, wd, x.shape[-1]).permute(0, 3, 1, 2)  # noqa: E731
        ssim = kornia_ssim(to_bchw(filled), to_bchw(target), window, max_val=1.0, eps=0.0)  # [B, 3, H, W]
        w = to_bchw(w)
    return 1.0 - (w * ssim).sum() / (w.sum() * 3).clamp_min(1e-12)


def sky_opacity_loss(alpha: torch.Tensor, sky_mask: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """L_o = -mean over sky pixels of log(1 - (1 - eps) O), O = accumulated opacity [..., H, W, 1].

    The cross-entropy of O against the target "transparent" on sky pixels: 0 at O = 0, -log(eps)
    at O = 1, finite gradient (at most (1 - eps) / eps) everywhere.
    """
    if alpha.shape[-1] != 1:
        raise ValueError(f"alpha must be [..., H, W, 1], got {tuple(alpha.shape)}")
    w = _mask(sky_mask, alpha, "sky_mask")
    ce = -torch.log((1.0 - alpha) + eps * alpha)  # = 1 - (1 - eps) O, exact at O = 0 and O = 1
    return (w * ce).sum() / w.sum().clamp_min(1e-12)


def static_opacity_loss(alpha: torch.Tensor, static_mask: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """L_o's other half: -mean over static pixels of log(eps + (1 - eps) O), O = accumulated
    opacity [..., H, W, 1]: the cross-entropy of O against the target "opaque" where the photo
    shows the static scene (neither sky nor transient). 0 at O = 1, -log(eps) at O = 0.

    Not in the paper. Without it the sky, composed behind the Gaussians, can paint the ground:
    trained runs on the generated scene let the cubemap's lower hemisphere show through
    half-transparent ground Gaussians, which does not carry over to held-out photos (another
    appearance gives another "ground"); docs/results.md.
    """
    if alpha.shape[-1] != 1:
        raise ValueError(f"alpha must be [..., H, W, 1], got {tuple(alpha.shape)}")
    w = _mask(static_mask, alpha, "static_mask")
    ce = -torch.log(eps + (1.0 - eps) * alpha)
    return (w * ce).sum() / w.sum().clamp_min(1e-12)


def total_variation(cubemap: torch.Tensor, seamless: bool = True) -> torch.Tensor:
    """TV of a cubemap [..., 6, C, L, L]: mean squared difference of horizontally adjacent
    texels plus that of vertically adjacent texels.

    With ``seamless`` the pairs across the 12 face edges count too (each from both faces), via
    the one-texel border of ``pad_cubemap``; without it, only pairs inside faces.
    """
    if cubemap.ndim < 4 or cubemap.shape[-4] != 6 or cubemap.shape[-1] != cubemap.shape[-2]:
        raise ValueError(f"cubemap must be [..., 6, C, L, L], got {tuple(cubemap.shape)}")
    if seamless:
        p = pad_cubemap(cubemap)
        dx = p[..., 1:-1, 1:] - p[..., 1:-1, :-1]
        dy = p[..., 1:, 1:-1] - p[..., :-1, 1:-1]
    else:
        dx = cubemap[..., :, 1:] - cubemap[..., :, :-1]
        dy = cubemap[..., 1:, :] - cubemap[..., :-1, :]
    zero = cubemap.new_zeros(())
    return (dx.square().mean() if dx.numel() else zero) + (dy.square().mean() if dy.numel() else zero)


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
) -> dict[str, torch.Tensor]:
    """All terms and ``"total"`` = lambda1 L1 + lambda2 (1 - SSIM) + lambda3 L_o (+ lambda_opaque
    times its static half, ``LossConfig.opaque_static``) + lambda4 TV + lambda5 L_md for one
    composed image ``pred`` [H, W, 3] against the photo ``target``.

    ``transient_mask`` marks pixels to ignore (people, cars: neither sky nor static); ``alpha`` is
    the accumulated Gaussian opacity [H, W, 1]; ``implicit_cubemap`` is T_sky [6, C, L, L], None
    without one (then no TV). ``sky_module=False`` (Gaussians model the sky) drops L_o.
    ``sky_level`` [B]: the appearance's sky level error (``Appearance.sky_level``; None without
    the sky colour match), its mean weighted by ``lambda_sky_level`` (term ``level``).
    Switched-off terms are absent from the dict. The inputs that only switched-off terms read may
    be None (the plain baseline has no masks and no embeddings).
    """
    cfg = config or LossConfig()
    keep = 1.0 - _mask(transient_mask, pred, "transient_mask") if cfg.pseudo_masks else torch.ones_like(pred[..., :1])
    terms = {"l1": masked_l1(pred, target, keep), "dssim": masked_dssim(pred, target, keep, cfg.ssim_window)}
    weights = {"l1": cfg.lambda_l1, "dssim": cfg.lambda_ssim}
    if sky_module:
        terms["opacity"] = sky_opacity_loss(alpha, sky_mask, cfg.opacity_eps)
        weights["opacity"] = cfg.lambda_opacity
        if cfg.opaque_static:
            static = (1.0 - _mask(transient_mask, alpha, "transient_mask")) * (1.0 - _mask(sky_mask, alpha, "sky_mask"))
            terms["opaque"] = static_opacity_loss(alpha, static, cfg.opacity_eps)
            weights["opaque"] = cfg.lambda_opaque
    if cfg.tv and implicit_cubemap is not None:
        terms["tv"] = total_variation(implicit_cubemap)
        weights["tv"] = cfg.lambda_tv
    if sky_level is not None and cfg.lambda_sky_level > 0:
        terms["level"] = sky_level.mean()
        weights["level"] = cfg.lambda_sky_level
    if cfg.mutual_distillation:
        terms["md"] = mutual_distillation(l_s, l_b)
        weights["md"] = cfg.lambda_md
    terms["total"] = sum(weights[k] * terms[k] for k in weights)
    return terms
