"""Zero-copy passage of torch tensors to Warp arrays, and launching on torch's stream."""

from __future__ import annotations

import contextlib

import torch
import warp as wp

# Report warnings only: no banner, no per-module load timings.
wp.config.log_level = wp.LOG_WARNING
wp.init()


def warp_device(device: torch.device) -> wp.context.Device:
    """The Warp device of a torch device ("cpu" or "cuda:N")."""
    return wp.device_from_torch(device)


def to_warp(t: torch.Tensor, dtype=None) -> wp.array:
    """A Warp view of ``t`` (made contiguous, detached); ``dtype`` a Warp vector type groups
    the last dimension (e.g. [N,3] float32 -> wp.vec3 [N])."""
    t = t.detach().contiguous()
    return wp.from_torch(t, dtype=dtype) if dtype is not None else wp.from_torch(t)


@contextlib.contextmanager
def on_stream(device: torch.device):
    """Launch Warp kernels on torch's current stream of ``device`` (no-op on the CPU)."""
    if device.type == "cuda":
        with wp.ScopedStream(wp.stream_from_torch(device)):
            yield
    else:
        yield
