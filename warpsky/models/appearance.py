"""Neural in-the-wild Gaussians: per-Gaussian features F and the colour-residual MLP.

Shapes: N Gaussians; SH coefficients ``sh`` [N, K, 3] (K = (degree + 1)^2, DC first, gsplat's
layout) or plain colours [N, 3]; features F [N, D] with D = 3 + 6 * n_freqs; an image code
(concat(l_sf, l_b)) [E_img]. The MLP sees the DC colour C0 * sh[:, 0] + 0.5, F and the image
code, and returns a colour residual [N, 3]; :func:`bake_residual` adds it to the DC term, so the
result is plain 3DGS SH (or colours) for the rasteriser.
"""

from __future__ import annotations

import torch
from torch import nn

from warpsky.kernels.sh import SH_C0  # degree-0 SH constant: colour = SH_C0 * dc + 0.5 (3DGS)

from .encoding import positional_encoding


def init_gaussian_features(means: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """Initial features F [N, 3 + 6 n_freqs] of Gaussians at ``means`` [N, 3] (world units):
    the positional encoding of the means mapped into [-1, 1]^3 by their bounding box
    (centre and half the largest extent)."""
    if means.ndim != 2 or means.shape[1] != 3 or means.shape[0] == 0:
        raise ValueError(f"means must be [N>0, 3], got {tuple(means.shape)}")
    lo, hi = means.amin(0), means.amax(0)
    half = ((hi - lo).amax() / 2).clamp_min(1e-12)
    return positional_encoding((means - (lo + hi) / 2) / half, n_freqs)


def dc_colors(sh_or_colors: torch.Tensor | tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """[N, 3] view-independent colour: SH_C0 * sh[:, 0] + 0.5 for SH [N, K, 3] or an SH pair
    (:func:`bake_residual`), else the colours."""
    if isinstance(sh_or_colors, tuple):
        sh_or_colors = sh_or_colors[0]
    return SH_C0 * sh_or_colors[:, 0] + 0.5 if sh_or_colors.ndim == 3 else sh_or_colors


def bake_residual(sh_or_colors: torch.Tensor | tuple[torch.Tensor, torch.Tensor], residual: torch.Tensor) -> torch.Tensor:
    """SH [N, K, 3] with residual [N, 3] / SH_C0 added to the DC coefficients (the rendered
    colour moves by ``residual``), or colours [N, 3] + residual. Not in place. The SH may come as
    a pair (DC [N, 1, 3], higher bands [N, K-1, 3]), as :func:`warpsky.rasterize` takes them:
    then they are concatenated once, here, with no slices of a concatenation (whose backward
    is a zero fill and a copy of all [N, K, 3] each)."""
    if isinstance(sh_or_colors, torch.Tensor) and sh_or_colors.ndim == 2:
        return sh_or_colors + residual
    dc, rest = sh_or_colors if isinstance(sh_or_colors, tuple) else (sh_or_colors[:, :1], sh_or_colors[:, 1:])
    return torch.cat([dc + (residual / SH_C0).unsqueeze(1), rest], dim=1)


def image_code(l_sf: torch.Tensor, l_b: torch.Tensor) -> torch.Tensor:
    """The MLP's image code [E1 + E2] of one image: concat(``l_sf`` [1, E1], ``l_b`` [1, E2])."""
    return torch.cat([l_sf, l_b], dim=1)[0]


def bake_dc(mlp: nn.Module, dc: torch.Tensor, features: torch.Tensor | None, l_sf: torch.Tensor,
            l_b: torch.Tensor) -> torch.Tensor:
    """The DC coefficients [N, 1, 3] with ``mlp``'s colour residual for one image baked in (as
    :func:`bake_residual` does): the residual of the DC colour of ``dc`` [N, 1, 3], the features
    [N, D] (or None) and the image code concat(``l_sf`` [1, E1], ``l_b`` [1, E2]). From the
    embeddings to the baked term in one function, which the training step runs as one CUDA
    graph (:class:`warpsky.train.graphs.MLPGraphs`)."""
    residual = mlp(dc_colors(dc), features, image_code(l_sf, l_b))
    return dc + (residual / SH_C0).unsqueeze(1)


def affine_colors(sh_or_colors: torch.Tensor, gain: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """SH [N, K, 3] (or colours [N, 3]) whose rendered colour c becomes gain * c + offset (gain,
    offset [3]; before the rasteriser's clamp at 0): for SH every coefficient times the gain and
    (0.5 (gain - 1) + offset) / SH_C0 added to the DC term, since c = SH_C0 dc + 0.5 + (the higher
    bands). Not in place."""
    if sh_or_colors.ndim == 2:
        return gain * sh_or_colors + offset
    shift = (0.5 * (gain - 1.0) + offset).expand(sh_or_colors.shape[0], 3)
    return bake_residual(sh_or_colors * gain, shift)


class AppearanceMLP(nn.Module):
    """(DC colour [N, 3], F [N, feature_dim] or None, image code [image_dim]) -> residual [N, 3].

    ``feature_dim = 0`` is the "w/o feature F" ablation. The image-code part of the first layer
    is computed once per image and broadcast over the Gaussians. The last layer starts at 1/100
    of PyTorch's default scale, so training starts near plain 3DGS colours.
    """

    def __init__(self, feature_dim: int, image_dim: int, hidden: int = 64):
        super().__init__()
        self.feature_dim = feature_dim
        self.gaussian_in = nn.Linear(3 + feature_dim, hidden)
        self.image_in = nn.Linear(image_dim, hidden, bias=False)
        self.body = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 3))
        with torch.no_grad():
            self.body[-1].weight.mul_(0.01)
            self.body[-1].bias.zero_()

    def forward(self, colors: torch.Tensor, features: torch.Tensor | None, image_code: torch.Tensor) -> torch.Tensor:
        if colors.ndim != 2 or colors.shape[1] != 3:
            raise ValueError(f"colors must be [N, 3], got {tuple(colors.shape)}")
        if self.feature_dim:
            if features is None or features.shape != (colors.shape[0], self.feature_dim):
                got = None if features is None else tuple(features.shape)
                raise ValueError(f"features must be [{colors.shape[0]}, {self.feature_dim}], got {got}")
            x = torch.cat([colors, features], dim=1)
        else:
            if features is not None:
                raise ValueError("features must be None when the model has no per-Gaussian feature")
            x = colors
        if image_code.shape != (self.image_in.in_features,):
            raise ValueError(f"image_code must be [{self.image_in.in_features}], got {tuple(image_code.shape)}")
        return self.body(self.gaussian_in(x) + self.image_in(image_code))
