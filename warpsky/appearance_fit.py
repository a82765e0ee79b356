"""Test-time optimisation of a held-out photo's appearance codes, as NeRF-W and WildGaussians
evaluate under the half protocol.

The encoders read the photo's embeddings l_s, l_b from some of its columns (the left half:
:meth:`SplatModel.view_appearance <warpsky.model.SplatModel.view_appearance>` with ``columns``);
:func:`fit_codes` then moves those two embeddings, and nothing else, by Adam to lower the
photometric loss that training uses (:func:`warpsky.losses.photometric_loss`: lambda1 L1 +
lambda2 D-SSIM, transient pixels out) between the render and the photo on the same columns. The
whole view is rendered and the columns are cut from it (so every Gaussian lies on the screen as
when the view is scored); the photo's other columns are never read. The Gaussians and the
networks stay frozen (gradients reach only the two embeddings; no model parameter moves or
gets a ``.grad``); the sky colour match is recomputed from the photo's columns for the moving
l_s at every step, with no gradient through its gain, as the encoders' appearance has it.
Deterministic: no random draw (the sky rays go through the pixel centres). The caller adds the
building colour match (``view_appearance(view, colour_match=True, columns=..., codes=...)``)
and scores the other columns (:func:`warpsky.eval.evaluate_views`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from warpsky.config import LossConfig
from warpsky.losses import photometric_loss
from warpsky.model import SplatModel

#: embeddings (l_s [1, E], l_b [1, E]) of one photo
Codes = tuple[torch.Tensor, torch.Tensor]


@dataclass(frozen=True)
class AppearanceFit:
    """How a photo's codes are fitted: ``steps`` Adam steps (0: the encoders' codes as they
    are), learning rate ``rate`` (> 0; the embeddings' units a step, as Adam moves each entry
    by about that much), on the photometric weights of ``loss`` (the run's LossConfig: lambda_l1,
    lambda_ssim, ssim_window, pseudo_masks). ValueError naming the flag (``--fit-appearance``,
    ``--fit-rate``) for steps that are not a whole number >= 0 or a rate that is not a finite
    number > 0."""

    steps: int
    rate: float = 0.01
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ValueError(f"--fit-appearance must be a whole number of steps >= 0 (0: no fit), got {self.steps!r}")
        if isinstance(self.rate, bool) or not isinstance(self.rate, (int, float)) or not (
                math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"--fit-rate must be a finite number > 0, got {self.rate!r}")


@dataclass(frozen=True)
class FittedCodes:
    """What :func:`fit_codes` gives: the fitted ``l_s``, ``l_b`` [1, E] (detached, on the
    model's device), the photometric loss on the fitted columns at the encoders' codes
    (``loss_before``) and at the fitted ones (``loss_after``; the same number for 0 steps), and
    the fit's wall time ``seconds`` [s]."""

    l_s: torch.Tensor
    l_b: torch.Tensor
    loss_before: float
    loss_after: float
    seconds: float

    @property
    def codes(self) -> Codes:
        """(l_s, l_b), as :meth:`SplatModel.view_appearance <warpsky.model.SplatModel.view_appearance>` takes them."""
        return self.l_s, self.l_b


def require_codes(model: SplatModel) -> None:
    """ValueError naming ``--fit-appearance`` unless ``model`` reads a photo's appearance through
    photo encoders (a plain 3DGS baseline, or a masks-only run, has no codes to fit)."""
    if not model.models_appearance:
        kind = "plain 3DGS, trained with --baseline" if model.networks is None else "masks only: appearance_model off"
        raise ValueError(f"--fit-appearance fits a photo's appearance codes, and this run has none ({kind})")


def columns_loss(model: SplatModel, view: dict, codes: Codes, columns: slice, loss: LossConfig) -> torch.Tensor:
    """:func:`~warpsky.losses.photometric_loss` [] of the render of ``view`` (a view dict on the
    model's device, :func:`warpsky.model.device_view`, with its masks) under ``codes`` (with the
    sky colour match of ``columns``, no building colour match) against its photo, both cut to
    ``columns``, the view's transient pixels out; differentiable in the codes."""
    image = model.render(view, model.view_appearance(view, columns=columns, codes=codes))["image"][:, columns]
    transient = view["transient"][:, columns] if "transient" in view else None
    return photometric_loss(image, view["image"][:, columns], transient, loss)


def fit_codes(model: SplatModel, view: dict, fit: AppearanceFit, columns: slice) -> FittedCodes:
    """Fit the appearance codes of ``view``'s photo on its ``columns`` (module doc): start from
    the encoders' l_s, l_b of those columns, then ``fit.steps`` Adam steps at ``fit.rate`` on
    :func:`columns_loss`. ``view`` as there; every model parameter is left as it was.
    ValueError for a model without codes (:func:`require_codes`), and naming ``--fit-rate`` when
    the loss ends non-finite."""
    require_codes(model)
    t0 = time.perf_counter()
    with torch.no_grad():
        start = model.view_appearance(view, columns=columns)
    l_s, l_b = (c.detach().clone().requires_grad_(True) for c in (start.l_s, start.l_b))
    adam = torch.optim.Adam([l_s, l_b], lr=fit.rate)
    first = None
    with torch.enable_grad():
        for _ in range(fit.steps):
            loss = columns_loss(model, view, (l_s, l_b), columns, fit.loss)
            if first is None:
                first = loss.detach()
            l_s.grad, l_b.grad = torch.autograd.grad(loss, [l_s, l_b])  # the codes' alone: no parameter's .grad
            adam.step()
    with torch.no_grad():
        last = columns_loss(model, view, (l_s, l_b), columns, fit.loss)
    before, after = (float(last) if first is None else float(first)), float(last)
    if not math.isfinite(after):
        raise ValueError(f"the appearance fit of {view.get('name')!r} ended with loss {after} (from {before}): "
                         f"lower --fit-rate (now {fit.rate})")
    return FittedCodes(l_s.detach(), l_b.detach(), before, after, time.perf_counter() - t0)
