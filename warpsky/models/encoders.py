"""Appearance encoders: photo encoders (building, sky) and the fine sky encoder over a cubemap."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _conv_stack(channels: tuple[int, ...]) -> nn.Sequential:
    """3x3 stride-2 convolutions with leaky ReLUs (slope 0.1), from RGB to channels[-1].

    Leaky, not plain ReLUs: with plain ones the building encoder of a trained run had every unit
    dead (the same embedding for every photo, so no appearance at all; docs/results.md).
    """
    layers: list[nn.Module] = []
    c_in = 3
    for c in channels:
        layers += [nn.Conv2d(c_in, c, kernel_size=3, stride=2, padding=1), nn.LeakyReLU(0.1)]
        c_in = c
    return nn.Sequential(*layers)


def resize_longer_side(images: torch.Tensor, size: int) -> torch.Tensor:
    """[B, C, H, W] resized (bilinear, antialiased, aspect kept) so that max(H, W) == size."""
    h, w = images.shape[-2:]
    scale = size / max(h, w)
    out = (max(1, round(h * scale)), max(1, round(w * scale)))
    if out == (h, w):
        return images
    return F.interpolate(images, size=out, mode="bilinear", antialias=True, align_corners=False)


class PhotoEncoder(nn.Module):
    """A small CNN: photo [B, 3, H, W] x mask [B, 1, H, W] -> embedding [B, embedding_dim].

    The masked photo (linear values in [0, 1]) is resized so its longer side is ``input_size``,
    passed through stride-2 convolutions, averaged over the image and projected. Used twice:
    the building encoder (static mask -> l_b) and the sky encoder (sky mask -> l_s).
    """

    def __init__(self, embedding_dim: int = 32, input_size: int = 256, channels: tuple[int, ...] = (16, 32, 64, 64)):
        super().__init__()
        self.input_size = input_size
        self.features = _conv_stack(channels)
        self.head = nn.Linear(channels[-1], embedding_dim)

    def forward(self, photo: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.embed(self.prepare(photo, mask))

    def prepare(self, photo: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The network's input [B, 3, h, w] (max(h, w) == ``input_size``): the masked photo resized."""
        return resize_longer_side(photo * mask, self.input_size)

    def embed(self, x: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Embedding [B, embedding_dim] of an input ``x`` [B, 3, h, w] made by :meth:`prepare`.

        ``valid`` [2] int64 (h, w) on x's device: ``x`` is that input zero-padded at the bottom
        and right to a larger fixed size, and the result is the unpadded one's (to float
        rounding): each layer's output is zeroed past its valid ceil(h / 2) x ceil(w / 2) (what
        the next stride-2, padding-1 convolution reads there as padding) and the mean runs over the
        valid part only. Sizes held on the device, not the host, so that one CUDA graph of fixed
        shapes serves every crop size (:mod:`warpsky.train.graphs`)."""
        if valid is None:
            return self.head(self.features(x).mean(dim=(-2, -1)))
        h, w = valid[0], valid[1]
        layers = list(self.features)
        for conv, act in zip(layers[::2], layers[1::2]):
            x = act(conv(x))
            h, w = (h + 1) // 2, (w + 1) // 2
            rows = torch.arange(x.shape[-2], device=x.device)[:, None] < h
            cols = torch.arange(x.shape[-1], device=x.device)[None, :] < w
            x = x * (rows & cols).to(x.dtype)
        return self.head(x.sum(dim=(-2, -1)) / (h * w).to(x.dtype))


class FineSkyEncoder(nn.Module):
    """Light CNN over an explicit RGB cubemap: (l_s [B, E], cubemap [B, 6, 3, L, L]) ->
    l_sf [B, E + code_dim] = concat(l_s, code).

    Each face is resized to ``input_size``, convolved (faces share the weights) and averaged;
    the six face vectors, in face order, are projected to the code, so the code knows which
    face (which direction) holds what.
    """

    def __init__(self, code_dim: int = 32, input_size: int = 64, channels: tuple[int, ...] = (16, 32, 32)):
        super().__init__()
        self.input_size = input_size
        self.features = _conv_stack(channels)
        self.head = nn.Linear(6 * channels[-1], code_dim)

    def forward(self, l_s: torch.Tensor, cubemap: torch.Tensor) -> torch.Tensor:
        b, _, c, L, _ = cubemap.shape
        faces = resize_longer_side(cubemap.reshape(b * 6, c, L, L), self.input_size)
        per_face = self.features(faces).mean(dim=(-2, -1)).reshape(b, -1)
        return torch.cat([l_s, self.head(per_face)], dim=-1)
