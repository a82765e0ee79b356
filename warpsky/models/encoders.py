"""Appearance encoders: photo encoders (building, sky) and the fine sky encoder over a cubemap."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _conv_stack(channels: tuple[int, ...], groups: int = 1, device: str | None = None) -> nn.Sequential:
    """3x3 stride-2 convolutions with leaky ReLUs (slope 0.1), from RGB to channels[-1]; with
    ``groups`` g, g such stacks side by side as grouped convolutions (3 g channels in, g
    channels[-1] out). ``device`` "meta": no initialisation (and no draw from the RNG).

    Leaky, not plain ReLUs: with plain ones the building encoder of a trained run had every unit
    dead (the same embedding for every photo, so no appearance at all; docs/results.md).
    """
    layers: list[nn.Module] = []
    c_in = 3
    for c in channels:
        layers += [nn.Conv2d(groups * c_in, groups * c, kernel_size=3, stride=2, padding=1, groups=groups, device=device),
                   nn.LeakyReLU(0.1)]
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
        x = resize_longer_side(photo * mask, self.input_size)
        return self.head(self.features(x).mean(dim=(-2, -1)))


class PhotoEncoderPair(nn.Module):
    """The sky and the building :class:`PhotoEncoder` as one network of two groups: photo [B, 3,
    H, W] x masks [B, 2, H, W] (sky, static) -> (l_s [B, E], l_b [B, E]).

    Each layer is one grouped convolution (groups=2: the first half of its channels the sky
    encoder's, the second the building encoder's), the two heads one grouped 1x1 convolution of
    the averaged features, so a step launches each layer once, not twice (issue 14): about 20
    ops fewer a step, forward and backward, for the same arithmetic as two PhotoEncoders
    (:func:`pack_encoders`; checked in tests/test_models.py).
    """

    def __init__(self, embedding_dim: int = 32, input_size: int = 256, channels: tuple[int, ...] = (16, 32, 64, 64)):
        super().__init__()
        # the two encoders are initialised as the model made them before the pair (the building
        # encoder, then the sky's), so that a seed gives the same weights and the same draws after
        building = PhotoEncoder(embedding_dim, input_size, channels)
        sky = PhotoEncoder(embedding_dim, input_size, channels)
        self.input_size = input_size
        self.features = _conv_stack(channels, groups=2, device="meta").to_empty(device="cpu")
        self.head = nn.Conv2d(2 * channels[-1], 2 * embedding_dim, kernel_size=1, groups=2,
                              device="meta").to_empty(device="cpu")
        self.load_state_dict(pack_encoders(sky.state_dict(), building.state_dict()))

    def forward(self, photo: torch.Tensor, masks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = photo.shape[0]
        x = (photo[:, None] * masks[:, :, None]).flatten(1, 2)  # [B, 6, H, W]: sky-masked RGB, static-masked RGB
        f = self.features(resize_longer_side(x, self.input_size)).mean(dim=(-2, -1), keepdim=True)  # [B, 2 C, 1, 1]
        l_s, l_b = self.head(f).view(b, 2, -1).unbind(1)
        return l_s, l_b


def encoder_parameter_names(layers: int) -> list[str]:
    """The parameter names of a :class:`PhotoEncoder` of ``layers`` convolutions, in the order of
    its ``named_parameters`` (as an optimiser lists them); a :class:`PhotoEncoderPair` has the
    same names and order."""
    return [f"features.{2 * i}.{kind}" for i in range(layers) for kind in ("weight", "bias")] + ["head.weight", "head.bias"]


def pack_encoders(sky: dict[str, torch.Tensor], building: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A :class:`PhotoEncoderPair` state from the states of two :class:`PhotoEncoder` (the same
    names, :func:`encoder_parameter_names`): each tensor of the sky encoder stacked over the
    building encoder's along the output channels, the heads' weights [E, C] as 1x1 kernels [2 E,
    C, 1, 1]. The same for any per-parameter tensors of those shapes, e.g. Adam's moments."""
    out = {name: torch.cat([sky[name], building[name]], dim=0) for name in sky}
    out["head.weight"] = out["head.weight"][:, :, None, None]
    return out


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
