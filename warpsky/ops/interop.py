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


_streams: dict[tuple[int, int], wp.Stream] = {}


def _warp_stream(device: torch.device) -> wp.Stream:
    """Warp's handle of torch's current stream on ``device``, made once per stream: making one
    registers the stream with Warp and dropping it unregisters it, which every launch would
    otherwise pay for."""
    stream = torch.cuda.current_stream(device)
    key = (stream.device_index, stream.cuda_stream)
    if key not in _streams:
        _streams[key] = wp.stream_from_torch(stream)
    return _streams[key]


@contextlib.contextmanager
def on_stream(device: torch.device):
    """Launch Warp kernels on torch's current stream of ``device`` (no-op on the CPU, and when
    Warp already launches there). No device-side wait is added on entry: warpsky queues all its
    work, torch's and Warp's, on that one stream, which orders it."""
    if device.type != "cuda":
        yield
        return
    stream = _warp_stream(device)
    if stream.device.stream is stream:
        yield
        return
    with wp.ScopedStream(stream, sync_enter=False):
        yield
