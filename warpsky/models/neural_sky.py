"""Neural sky: a learnable implicit cubemap T_sky and an MLP (l_s, T_sky texel) -> RGB cubemap C_sky."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from warpsky.ops.cubemap import cubemap_directions

from .encoding import encoding_dim, positional_encoding


class NeuralSky(nn.Module):
    """Explicit sky cubemap C_sky [B, 6, 3, L, L] from sky embeddings l_s [B, embedding_dim].

    Every texel runs the same MLP on (l_s, its texel input): with ``implicit_cubemap`` the input
    is the learnable feature texel T_sky[f, :, i, j] (``self.implicit``, [6, C, L, L], the target
    of the TV loss); without it ("w/o implicit cubemap" ablation) the input is a fixed positional
    encoding of the texel's unit direction, i.e. a plain MLP of (direction, l_s). Face layout as in
    ``warpsky.ops.cubemap`` (docs/cubemap.md).

    ``embedding_dim`` = 0 (no photo encoders) gives one static sky: l_s is [B, 0].

    The output passes a sigmoid: linear-light RGB in (0, 1), the range of the rasteriser's colours.
    The MLP is two hidden ReLU layers of ``hidden`` units, kept as 1x1 convolutions (their weights
    are the state dict's) and computed as matrix products over the texels in texel-major order,
    [6 L L, channels]: the same arithmetic, without the convolutions' layout conversions (cuDNN's
    NCHW to NHWC and back around each) and about 1.8x faster forward and backward on the CPU. The
    l_s part of the first layer is one matrix-vector product per image, broadcast over texels;
    for one image, as training takes them, it joins the first layer's bias, which spares a pass
    over the [6 L L, hidden] activations each way (an add forward, a sum backward: 100 MB each
    for the default sky).
    """

    def __init__(
        self,
        embedding_dim: int = 32,
        channels: int = 8,
        size: int = 256,
        hidden: int = 64,
        implicit_cubemap: bool = True,
        direction_freqs: int = 4,
    ):
        super().__init__()
        self.size = size
        self.embedding_dim = embedding_dim
        if implicit_cubemap:
            self.implicit = nn.Parameter(0.1 * torch.randn(6, channels, size, size))
            texel_dim = channels
        else:
            self.implicit = None
            dirs = cubemap_directions(size).reshape(-1, 3)
            code = positional_encoding(dirs, direction_freqs).reshape(6, size, size, -1).permute(0, 3, 1, 2)
            self.register_buffer("direction_code", code.contiguous(), persistent=False)
            texel_dim = encoding_dim(direction_freqs)
        self.texel_in = nn.Conv2d(texel_dim, hidden, kernel_size=1)
        self.embedding_in = nn.Linear(embedding_dim, hidden, bias=False) if embedding_dim else None
        self.body = nn.Sequential(
            nn.ReLU(),
            nn.Conv2d(hidden, hidden, kernel_size=1),
            nn.ReLU(),
            nn.Conv2d(hidden, 3, kernel_size=1),
            nn.Sigmoid(),
        )

    def texel_inputs(self) -> torch.Tensor:
        """[6, D, L, L]: T_sky, or the direction encoding when the implicit cubemap is off."""
        return self.implicit if self.implicit is not None else self.direction_code

    def forward(self, l_s: torch.Tensor) -> torch.Tensor:
        if l_s.ndim != 2 or l_s.shape[1] != self.embedding_dim:
            raise ValueError(f"l_s must be [B, {self.embedding_dim}], got {tuple(l_s.shape)}")
        b, L = l_s.shape[0], self.size
        inputs = self.texel_inputs()
        texels = inputs.permute(0, 2, 3, 1).reshape(-1, inputs.shape[1])  # [6 L L, D]
        if self.embedding_in is not None and b == 1:  # one image (training): l_s's term is a bias
            bias = self.texel_in.bias + self.embedding_in(l_s)[0]
            h = F.linear(texels, self.texel_in.weight.flatten(1), bias).unsqueeze(0)  # [1, 6 L L, H]
        else:
            h = _pointwise(self.texel_in, texels).unsqueeze(0)  # [1, 6 L L, H], shared by all images
            if self.embedding_in is not None:
                h = h + self.embedding_in(l_s)[:, None, :]  # [B, 6 L L, H]
        for layer in self.body:
            h = _pointwise(layer, h) if isinstance(layer, nn.Conv2d) else layer(h)
        return h.expand(b, -1, 3).reshape(b, 6, L, L, 3).permute(0, 1, 4, 2, 3)  # [B, 6, 3, L, L]


def _pointwise(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """The 1x1 convolution ``conv`` applied to channels-last values x [..., C_in]: [..., C_out]."""
    return F.linear(x, conv.weight.flatten(1), conv.bias)
