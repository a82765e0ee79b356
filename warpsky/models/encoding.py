"""Frequency (NeRF-style) positional encoding shared by the sky and appearance models."""

from __future__ import annotations

import math

import torch


def encoding_dim(n_freqs: int) -> int:
    """Output dimension of :func:`positional_encoding` for 3-d inputs: 3 + 6 * n_freqs."""
    return 3 + 6 * n_freqs


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """[N, 3] -> [N, 3 + 6 n_freqs]: ``x`` followed by sin(2^k pi x) and cos(2^k pi x) for
    k = 0..n_freqs-1 (all sines, then all cosines, each block ordered by k then coordinate).

    Meant for inputs in about [-1, 1] (the lowest frequency has period 2).
    """
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must be [N, 3], got {tuple(x.shape)}")
    if n_freqs < 0:
        raise ValueError(f"n_freqs must be >= 0, got {n_freqs}")
    scales = math.pi * 2.0 ** torch.arange(n_freqs, device=x.device, dtype=x.dtype)
    angles = (x[:, None, :] * scales[:, None]).reshape(x.shape[0], -1)  # [N, n_freqs * 3]
    return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=1)
