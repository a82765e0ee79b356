"""Zero-copy passage of torch tensors to Warp arrays, and launching on torch's stream."""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import struct

import torch
import warp as wp

# Report warnings only: no banner, no per-module load timings.
wp.config.log_level = wp.LOG_WARNING
wp.init()


@functools.cache
def warp_device(device: torch.device) -> wp.context.Device:
    """The Warp device of a torch device ("cpu" or "cuda:N"), looked up once per device."""
    return wp.device_from_torch(device)


def to_warp(t: torch.Tensor, dtype=None, strided: bool = False):
    """A Warp kernel argument viewing ``t`` (detached): the low-level array descriptor, which
    costs less than a ``wp.array`` to make and to launch with (docs/benchmarks.md); it keeps the
    viewed tensor alive. ``dtype`` a Warp vector or matrix type groups the last dimension(s)
    (e.g. [N,3] float32 -> wp.vec3 [N]); None takes the scalar type of ``t``'s dtype. Like a
    torch op's, the view is valid for work queued on torch's stream.

    ``t`` is made contiguous (a copy where it is not), unless ``strided``: then a view with
    strides (a column slice, e.g.) is passed as it is, with no copy, where Warp can index it
    (the components of ``dtype`` contiguous, no broadcast dimension); the kernels index every
    array through its strides. A kernel that writes into ``t`` must get it that way or
    contiguous already, since a copy would take the writes.

    The descriptor is built here rather than by ``wp.from_torch(..., return_ctype=True)``, which
    makes the same one after checks for gradients and dtype families that warpsky never needs:
    2 against 8 us a view on the CPU, about 50 views a rasterize forward+backward
    (docs/benchmarks.md). TypeError when ``t``'s dtype is not the scalar type of ``dtype``,
    ValueError when its last dimensions are not ``dtype``'s shape."""
    torch_dtype, scalar_bytes, inner = _view_layout(dtype if dtype is not None else _warp_scalar(t.dtype))
    if t.dtype != torch_dtype:
        raise TypeError(f"cannot view a {t.dtype} tensor as Warp {_type_name(dtype, t)}: it needs {torch_dtype}")
    n_inner = len(inner)
    if n_inner and (t.dim() < n_inner or tuple(t.shape[-n_inner:]) != inner):
        raise ValueError(f"cannot view a tensor of shape {tuple(t.shape)} as Warp {_type_name(dtype, t)}: its last "
                         f"dimension(s) must be {inner}")
    # detached: the descriptor keeps this alias alive, never the caller's tensor, which may be a
    # custom Function's output (its grad_fn the node whose ctx holds the descriptor: a cycle)
    t = t.detach() if strided and _warp_can_view(t, dtype) else t.detach().contiguous()
    nd = t.dim() - n_inner
    if nd == 0:  # one vector or matrix: an array of one
        shape, strides, nd = (1, 0, 0, 0), (scalar_bytes, 0, 0, 0), 1  # as Warp makes it (one element)
    elif nd == 1:  # the common case, spelled out (a third of the cost of the general one)
        shape, strides = (t.shape[0], 0, 0, 0), (t.stride(0) * scalar_bytes, 0, 0, 0)
    elif nd > _MAX_DIMS:
        raise ValueError(f"cannot view a tensor of shape {tuple(t.shape)} as Warp {_type_name(dtype, t)}: Warp arrays "
                         f"have at most {_MAX_DIMS} dimensions")
    else:
        pad = (0,) * (_MAX_DIMS - nd)
        shape = (*t.shape[:nd], *pad)
        strides = (*(st * scalar_bytes for st in t.stride()[:nd]), *pad)
    desc = _ARRAY_T.from_buffer_copy(_PACKED.pack(t.data_ptr(), 0, *shape, *strides, nd, 0))
    desc._ref = t  # keeps the viewed memory alive for as long as the descriptor
    return desc


#: Warp's array descriptor type (``array_t``; its module differs between Warp versions), the
#: most dimensions it holds, and its fields packed in order: data and grad pointers, shape and
#: strides (bytes), ndim, flags. Filling it from bytes costs half what its constructor does.
_ARRAY_T = type(wp.from_torch(torch.zeros(1), return_ctype=True))
_MAX_DIMS = 4
_PACKED = struct.Struct(f"<QQ{_MAX_DIMS}i{_MAX_DIMS}iHH4x")
if ([(name, getattr(_ARRAY_T, name).offset) for name, _ in _ARRAY_T._fields_]
        != [("data", 0), ("grad", 8), ("shape", 16), ("strides", 32), ("ndim", 48), ("flags", 50)]
        or ctypes.sizeof(_ARRAY_T) != _PACKED.size):
    raise ImportError(f"warp {wp.__version__}: its array descriptor's layout is not the one warpsky.ops.interop packs")


@functools.cache
def _warp_scalar(torch_dtype: torch.dtype):
    """The Warp scalar type of a torch dtype (float32 -> wp.float32, int32 -> wp.int32, ...)."""
    return wp.dtype_from_torch(torch_dtype)


@functools.cache
def _view_layout(dtype) -> tuple[torch.dtype, int, tuple[int, ...]]:
    """(torch dtype, bytes per scalar, inner shape) of the tensors that view as an array of the
    Warp type ``dtype`` (a scalar, vector or matrix type)."""
    scalar = getattr(dtype, "_wp_scalar_type_", dtype)
    return wp.dtype_to_torch(scalar), ctypes.sizeof(scalar._type_), tuple(getattr(dtype, "_shape_", ()))


def _type_name(dtype, t: torch.Tensor) -> str:
    return (dtype if dtype is not None else _warp_scalar(t.dtype)).__name__


def _warp_can_view(t: torch.Tensor, dtype) -> bool:
    """Whether Warp views ``t`` with its own strides as an array of ``dtype``: its component
    dimensions (the last one for a vector type) contiguous, and no stride 0."""
    if 0 in t.stride():
        return False
    inner = len(getattr(dtype, "_shape_", ()))
    return inner == 0 or (t.dim() >= inner and t.stride(-1) == 1 and (inner == 1 or t.stride(-2) == t.shape[-1]))


@dataclasses.dataclass(frozen=True)
class Strided:
    """A tensor that :func:`to_warp_struct` passes with its strides (see :func:`to_warp`)."""

    tensor: torch.Tensor


@functools.cache
def _array_fields(struct) -> dict[str, tuple]:
    """(dtype, ndim) of each array field of the Warp struct type ``struct``, by name."""
    return {name: (var.type.dtype, var.type.ndim) for name, var in struct.vars.items() if wp.types.is_array(var.type)}


def to_warp_struct(struct, **fields):
    """An instance of the Warp struct type ``struct`` (a ``@wp.struct`` class) to launch with,
    every field given by name: an array field takes a torch tensor, viewed as :func:`to_warp`
    views it with the dtype the struct declares (so [N,3] float32 for a ``wp.vec3`` array) and
    made contiguous, or a tensor wrapped in :class:`Strided` (viewed with its strides, as
    ``to_warp(..., strided=True)`` does); any other field takes its value. The instance keeps
    the viewed tensors alive.

    Raises TypeError naming the fields missing or unknown, or a field's tensor of the wrong dtype;
    ValueError naming a field's tensor of the wrong inner shape or dimension count."""
    if fields.keys() != struct.vars.keys():
        missing = [k for k in struct.vars if k not in fields]
        unknown = [k for k in fields if k not in struct.vars]
        raise TypeError(f"{struct.key}: missing fields {missing}, unknown fields {unknown}")
    arrays = _array_fields(struct)
    inst = struct()
    native = inst.__ctype__()
    for name, value in fields.items():
        if name not in arrays:
            setattr(inst, name, value)
            continue
        dtype, ndim = arrays[name]
        strided = isinstance(value, Strided)
        if strided:
            value = value.tensor
        try:
            view = to_warp(value, dtype, strided=strided)
        except (TypeError, ValueError) as e:
            raise type(e)(f"{struct.key}.{name}: {e}") from None
        if view.ndim != ndim:
            raise ValueError(f"{struct.key}.{name}: expected a tensor of {ndim} dimension(s) of {dtype.__name__}, "
                             f"got shape {tuple(value.shape)}")
        # What Warp's own field setter does with a wp.array, minus building one (the cost of a
        # descriptor, not of an array): the native field gets the descriptor, the Python
        # attribute holds it (and so the tensor) for as long as the instance lives.
        setattr(native, name, view)
        inst.__dict__[name] = view
    return inst


def to_warp_array(t: torch.Tensor, dtype=None, strided: bool = False) -> wp.array:
    """A ``wp.array`` view of ``t`` (detached), for Warp's utilities (``wp.utils.array_scan``,
    ``radix_sort_pairs``) and kernels launched with arrays, not descriptors. Contiguous (a copy
    where ``t`` is not), unless ``strided``: then with ``t``'s strides where Warp can index them,
    as :func:`to_warp` passes them."""
    return wp.from_torch(t.detach() if strided and _warp_can_view(t, dtype) else t.detach().contiguous(), dtype=dtype)


_streams: dict[tuple[int, int], wp.Stream] = {}


def _warp_stream(device: torch.device) -> wp.Stream:
    """Warp's handle of torch's current stream on ``device``, made once per stream: making one
    registers the stream with Warp and dropping it unregisters it, which every launch would
    otherwise pay for. The stream is found by its raw handle, without the ``torch.cuda.Stream``
    object that ``torch.cuda.current_stream`` builds (a few times the cost of the rest of a
    call)."""
    index = device.index if device.index is not None else torch.cuda.current_device()
    key = (index, torch._C._cuda_getCurrentRawStream(index))
    stream = _streams.get(key)
    if stream is None:
        stream = _streams[key] = wp.stream_from_torch(torch.cuda.current_stream(index))
    return stream


@contextlib.contextmanager
def on_stream(device: torch.device):
    """Launch Warp kernels on torch's current stream of ``device`` (no-op on the CPU). No
    device-side wait is added: warpsky queues all its work, torch's and Warp's, on that one
    stream, which orders it.

    Warp's stream for the device is set to torch's and left so (not restored on exit), so
    the next call finds it there and costs a lookup: a scoped swap and its restore, two
    ``set_stream`` calls each, cost about 20 of them a training step (in-process A/B on an
    H200, 2026-12-25: the baseline's step 3-5 % shorter, the method's refine steps 4-7 %;
    docs/benchmarks.md). Warp's own allocations and utilities then run on torch's stream too.
    A call under another torch stream (``torch.cuda.stream(s)``) moves Warp's there, and the
    next call on the default stream moves it back."""
    if device.type == "cuda":
        stream = _warp_stream(device)
        if stream.device.stream is not stream:
            stream.device.set_stream(stream, sync=False)
    yield
