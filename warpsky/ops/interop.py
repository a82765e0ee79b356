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


def to_warp(t: torch.Tensor, dtype=None):
    """A Warp kernel argument viewing ``t`` (made contiguous, detached): the low-level array
    descriptor, which costs half of a ``wp.array`` to make and to launch with (about 11 against
    27 us here); ``dtype`` a Warp vector type groups the last dimension (e.g. [N,3] float32 ->
    wp.vec3 [N]). Like a torch op's, the view is valid for work queued on torch's stream."""
    return wp.from_torch(t.detach().contiguous(), dtype=dtype, return_ctype=True)


def to_warp_array(t: torch.Tensor, dtype=None) -> wp.array:
    """A ``wp.array`` view of ``t`` (contiguous, detached), for Warp's utilities
    (``wp.utils.array_scan``, ``radix_sort_pairs``) that take arrays, not descriptors."""
    return wp.from_torch(t.detach().contiguous(), dtype=dtype)


@contextlib.contextmanager
def on_stream(device: torch.device):
    """Launch Warp kernels on torch's current stream of ``device`` (no-op on the CPU)."""
    if device.type == "cuda":
        with wp.ScopedStream(wp.stream_from_torch(device)):
            yield
    else:
        yield
