"""CUDA graphs of the networks' parts for the training step (issue 14).

The method's step on a GPU is bound by the host: about 550 kernel launches a step against 7-8
ms of kernels (docs/benchmarks.md). Three of its parts run on inputs of one size at every step,
or can be made to (the fourth, the appearance MLP, below): the two photo encoders ((masked
photo, mask) -> l_s, l_b [1, E]), the neural sky (l_s [1, E] -> C_sky [1, 6, 3, L, L]) and the
fine sky encoder ((l_s, C_sky) -> l_sf [1, E + code]). :func:`capture_parts` captures each
once, forward and backward (:class:`GraphedModule`: torch's graph capture, with the parameters'
gradients put into their ``.grad`` by the backward rather than through autograd nodes); a step
then replays one graph where eager PyTorch launched each of their ops (about 57 of the step's
compute ops for the sky parts, about 45 for the encoders: the matrix products, activations,
convolutions and their backward; docs/benchmarks.md).

Under the sky colour match (the method's default) one graph holds them all with what joins
them (:class:`_PaddedAppearance`): the sky's lookup along the view's rays, the match and the TV
of the implicit cubemap, on a canvas that holds every training view. It is the one graph with
Warp kernels in it, so its replay is checked against the module once at capture
(:meth:`GraphedModule.check`), and where the capture or the check fails the parts above get a
graph each. Nothing in a graphed module may make a tensor from host data or read a value on
the host (the CPU tests look for both).

The encoders' input changes size from step to step (the photo's aspect and, with
``TrainConfig.appearance_crop``, the window read), so their graph runs on inputs zero-padded to
``input_size`` x ``input_size``, the valid size given as a device tensor
(:meth:`PhotoEncoder.embed <warpsky.models.encoders.PhotoEncoder.embed>`, the same values as the
unpadded input to float rounding); the mask multiply and the resize stay eager (no gradient
flows into the photo), both encoders' at once. The neural sky runs in the encoders' graph where
there are photo encoders. The appearance MLP's rows are the Gaussians, whose number changes at
every refine: its graph (:class:`MLPGraphs`) has room for more rows than there are, the rest
zero, and is captured again, larger, when the Gaussians outgrow it.

What keeps a replay right (tests/test_graphs.py checks values and gradients against the eager
modules on CUDA, over optimiser steps):

- **One replay of each graph between two optimiser steps.** A graphed backward hands autograd
  and the parameters its static gradient buffers, which the next replay overwrites (as torch's
  own graphed callables do; pytorch/pytorch issue 181723), so two replays before an optimiser
  step would lose the first one's gradients. The trainer captures only where a process renders
  one photo a step, and clears the gradients (``set_to_none``) after each step.
- **Only in the training step.** The outputs are static buffers too, overwritten by the next
  replay, so :meth:`SkyAwareModel.parts <warpsky.models.SkyAwareModel.parts>` routes the calls to
  the graphs only inside the trainer's appearance; evaluations, previews and renders (which may
  keep several appearances at once) run the eager modules.
- **The same parameter tensors.** A graph reads the parameters at the addresses it captured;
  loading a state copies into them (``nn.Module.load_state_dict``), nothing replaces them.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from warpsky.losses import total_variation
from warpsky.models import Appearance, SkyAwareModel, sky_match
from warpsky.models.appearance import bake_dc
from warpsky.ops.cubemap import cubemap_lookup


def captures_on(device: torch.device) -> bool:
    """Whether the networks' graphs are captured on ``device``: CUDA's only (the one test for
    it, of the trainer and :func:`capture_parts`; the CPU tests replace it to run the graphs'
    code through an emulated capture, tests/graph_emulation.py)."""
    return device.type == "cuda"


def _as_tuple(x) -> tuple:
    return x if isinstance(x, tuple) else (x,)


class GraphedModule:
    """``module``'s forward and backward captured as two CUDA graphs in a private memory pool,
    with ``samples`` (a tuple of tensors; those with ``requires_grad`` get gradients) giving the
    inputs' shapes: call it with inputs of those shapes (copied into the graph's static inputs
    unless they are those tensors) for the outputs (a tensor, or a tuple as the module returns),
    differentiable in the inputs that require gradients.

    Where torch's ``make_graphed_callables`` makes the parameters inputs of the replayed
    ``autograd.Function`` (one ``AccumulateGrad`` node each in every backward, made during the
    capture on the capture's stream, so each also waits on an event: the 50 network parameters
    took about 0.7 ms of a method step's profiled host time on an H100, 2026-12-25), the
    backward here puts the parameters' gradients straight into their ``.grad``: the graph's
    buffer itself where ``.grad`` is None, else added to it (a parameter that the step also
    uses outside the graph, as the TV loss reads the sky's texels). Those buffers belong to the
    graph, so as with torch's graphs the rules of the module doc hold: one replay between two
    optimiser steps, and the gradients cleared (set to None) after each.

    ``rows``: the indices of the inputs whose first dimension counts rows (the appearance MLP's
    Gaussians), of one size in ``samples``, the graph's capacity. A call may give them with any
    n rows up to it: they fill the static inputs' first n rows, the rest kept zero, and every
    output of the capacity's first size (a row output) comes back as its first n rows, its
    cotangent padded with zeros; the row inputs' gradients are their first n rows. A row's
    values reach no other row's outputs (as in a per-row MLP), so the padding changes nothing
    but the float rounding of the parameters' gradients, sums over more (zero) terms."""

    def __init__(self, module: nn.Module, samples: tuple[torch.Tensor, ...], warmup: int = 3,
                 rows: tuple[int, ...] = ()):
        self.module = module  # kept: the graphs read any tensor it made and holds (a constant of its forward)
        self.params = tuple(p for p in module.parameters() if p.requires_grad)
        self.inputs = tuple(s.detach().clone().requires_grad_(s.requires_grad) for s in samples)
        self.row_inputs = frozenset(rows)
        self.capacity = samples[rows[0]].shape[0] if rows else None
        if any(samples[i].shape[0] != self.capacity for i in rows):
            raise ValueError(f"the row inputs {rows} differ in their first size: "
                             f"{[tuple(samples[i].shape) for i in rows]}")
        self.grad_inputs = tuple(i for i, x in enumerate(self.inputs) if x.requires_grad)
        grad_inputs = [self.inputs[i] for i in self.grad_inputs]
        side = torch.cuda.Stream(self.inputs[0].device)
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):  # warm-ups off the capture (cuDNN's and cuBLAS's set-up)
            for _ in range(warmup):
                outs = [o for o in _as_tuple(module(*self.inputs)) if o.requires_grad]
                module_gradients(outs, tuple(torch.ones_like(o) for o in outs), grad_inputs, self.params)
        torch.cuda.current_stream().wait_stream(side)
        self.forward_graph, self.backward_graph = torch.cuda.CUDAGraph(), torch.cuda.CUDAGraph()
        # captured on the warm-ups' stream, which Warp's kernels (the lookup, the match, the TV)
        # already know: no Warp stream is registered inside the capture
        with torch.cuda.graph(self.forward_graph, stream=side):
            result = module(*self.inputs)
        self.single = not isinstance(result, tuple)
        outs = _as_tuple(result)
        self.grad_outputs_of = tuple(i for i, o in enumerate(outs) if o.requires_grad)
        self.row_outputs = frozenset(i for i, o in enumerate(outs) if rows and o.ndim and o.shape[0] == self.capacity)
        self.grad_outputs = tuple(torch.zeros_like(outs[i]) for i in self.grad_outputs_of)
        self.zero_cotangents = set(self.grad_outputs_of)  # the outputs whose static cotangent is all zero
        with torch.cuda.graph(self.backward_graph, pool=self.forward_graph.pool(), stream=side):
            self.input_grads, self.param_grads = module_gradients(
                [outs[i] for i in self.grad_outputs_of], self.grad_outputs, grad_inputs, self.params)
        self.outputs = tuple(o.detach() for o in outs)  # the autograd graph of the capture is dropped
        self.anchor = _anchor(self.inputs[0].device)
        with torch.no_grad():
            for i in self.row_inputs:
                self.inputs[i].zero_()
        self.filled = 0  # the row inputs' and row cotangents' rows past this are zero

    def take_rows(self, inputs: tuple[torch.Tensor, ...]) -> int | None:
        """The rows n of this call's row inputs (None without any); the static row inputs' and
        row cotangents' rows from n on are made zero where an earlier call wrote them. ValueError
        where the row inputs differ in rows or exceed the capacity."""
        if self.capacity is None:
            return None
        counts = {inputs[i].shape[0] for i in self.row_inputs}
        n = counts.pop()
        if counts or n > self.capacity:
            raise ValueError(f"row inputs of {sorted(counts | {n})} rows, for a graph of {self.capacity:,}")
        if n < self.filled:
            statics = [self.inputs[i] for i in self.row_inputs]
            statics += [g for g, i in zip(self.grad_outputs, self.grad_outputs_of) if i in self.row_outputs]
            with torch.no_grad():
                for static in statics:
                    static[n:self.filled].zero_()
        self.filled = n
        return n

    def __call__(self, *inputs: torch.Tensor):
        outs = _Replay.apply(self, self.anchor, *inputs)
        return outs[0] if self.single else outs

    def check(self, module: nn.Module, inputs: tuple[torch.Tensor, ...], tol: float = 1e-3) -> None:
        """RuntimeError unless a replay on ``inputs`` (of the sample's shapes; values unlike the
        sample's, so that a kernel the capture missed, whose output the replay leaves as it was,
        shows) gives ``module``'s eager outputs, and its backward of a loss of random weights on
        them the eager gradients of the parameters, each to ``tol`` of its largest magnitude.
        The parameters' gradients are None again after it, as they must be before (one replay
        between two optimiser steps)."""
        if any(p.grad is not None for p in self.params):
            raise ValueError("check the graph before any gradient is set: the parameters hold some")
        eager = _as_tuple(module(*inputs))
        g = torch.Generator(inputs[0].device).manual_seed(0)
        weights = [torch.randn(o.shape, generator=g, device=o.device, dtype=o.dtype) for o in eager]

        def loss(outs):
            return sum((o * w).sum() for o, w in zip(outs, weights) if o.requires_grad)

        expected = torch.autograd.grad(loss(eager), self.params, allow_unused=True)
        replayed = _as_tuple(self(*inputs))
        loss(replayed).backward()
        got = [p.grad for p in self.params]
        for p in self.params:
            p.grad = None
        named = {id(p): n for n, p in module.named_parameters()}
        pairs = [(f"output {i}", r, e) for i, (r, e) in enumerate(zip(replayed, eager))]
        pairs += [(named.get(id(p), "a parameter"), a, b) for p, a, b in zip(self.params, got, expected)]
        for what, a, b in pairs:
            if (a is None) != (b is None):
                raise RuntimeError(f"the graph's replay of {type(module).__name__} gives {what} "
                                   f"{'no' if a is None else 'a'} gradient where the module gives "
                                   f"{'one' if a is None else 'none'}")
            if a is None:
                continue
            err, scale = float((a.detach() - b.detach()).abs().max()), max(float(b.detach().abs().max()), 1e-8)
            if not err <= tol * scale:
                raise RuntimeError(f"the graph's replay of {type(module).__name__} differs from the module in "
                                   f"{what}: max abs difference {err:.3g} (scale {scale:.3g})")

    def deliver(self) -> None:
        """Put the backward graph's parameter gradients into the parameters' ``.grad``."""
        for p, g in zip(self.params, self.param_grads):
            if g is None:
                continue
            if p.grad is None:
                p.grad = g
            else:
                p.grad.add_(g)


def module_gradients(outputs: list[torch.Tensor], grad_outputs: tuple[torch.Tensor, ...], inputs: list[torch.Tensor],
                     params: tuple[torch.Tensor, ...]) -> tuple[tuple, tuple]:
    """(the gradients of ``inputs``, those of ``params``) of ``outputs`` with cotangents
    ``grad_outputs`` (``torch.autograd.grad``; None for what they do not reach), the parameters'
    laid out as the parameters are (their strides; a copy where autograd's differ):
    ``AccumulateGrad`` lays a ``.grad`` out so, ``autograd.grad`` does not (a convolution's
    weight gradient can come channels-last), and the fused Adam takes only gradients of their
    parameters' strides (the appearance graph's fine sky encoder on an H200, 2026-12-25).
    Inside a backward graph's capture the copies are part of the graph."""
    grads = torch.autograd.grad(outputs, [*inputs, *params], grad_outputs, allow_unused=True)
    laid = tuple(g if g is None or g.stride() == p.stride() else
                 torch.empty_strided(p.shape, p.stride(), dtype=p.dtype, device=p.device).copy_(g)
                 for g, p in zip(grads[len(inputs):], params))
    return grads[:len(inputs)], laid


@functools.cache
def _anchor(device: torch.device) -> torch.Tensor:
    """A leaf that requires a gradient and never gets one, an input of every replay on
    ``device``: where no input of a part requires a gradient (the encoders' photos), its outputs
    still do, for the parameters. One for all parts: at most one more node in a backward."""
    return torch.zeros((), device=device, requires_grad=True)


class _Replay(torch.autograd.Function):
    """One replay of a :class:`GraphedModule`'s forward graph; its backward replays the backward
    graph and delivers the parameters' gradients (no parameter is an input of this node; the
    module's ``anchor`` is, so that the outputs require gradients even where no input does)."""

    @staticmethod
    def forward(ctx, graphed: GraphedModule, _anchor: torch.Tensor, *inputs: torch.Tensor):
        n = graphed.take_rows(inputs)
        for i, (static, x) in enumerate(zip(graphed.inputs, inputs)):
            if i in graphed.row_inputs:
                static[:n].copy_(x)
            elif static.data_ptr() != x.data_ptr():
                static.copy_(x)
        graphed.forward_graph.replay()
        ctx.graphed, ctx.rows = graphed, n
        # new tensors on the static buffers, the row outputs' first n rows
        outs = tuple(o.detach()[:n] if i in graphed.row_outputs else o.detach() for i, o in enumerate(graphed.outputs))
        ctx.mark_non_differentiable(*(o for i, o in enumerate(outs) if i not in graphed.grad_outputs_of))
        ctx.set_materialize_grads(False)  # an output the loss does not reach: None, not a zero fill a step
        return outs

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, *grads: torch.Tensor):
        graphed = ctx.graphed
        n = ctx.rows
        for static, i in zip(graphed.grad_outputs, graphed.grad_outputs_of):
            if grads[i] is None:
                if i not in graphed.zero_cotangents:  # zero already where the last call gave none
                    static.zero_()
                    graphed.zero_cotangents.add(i)
                continue
            graphed.zero_cotangents.discard(i)
            if i in graphed.row_outputs:
                static[:n].copy_(grads[i])
            elif static.data_ptr() != grads[i].data_ptr():
                static.copy_(grads[i])
        graphed.backward_graph.replay()
        graphed.deliver()
        out = [None] * len(graphed.inputs)
        for i, g in zip(graphed.grad_inputs, graphed.input_grads):
            if g is not None:
                out[i] = g.detach()[:n] if i in graphed.row_inputs else g.detach()
        return (None, None, *out)


class _PaddedEncoders(nn.Module):
    """The sky and building photo encoders on their inputs stacked and zero-padded to a fixed
    size, ``valid`` [2] (h, w) their size before the padding: (x [2, 3, S, S]: the sky
    encoder's input, then the building encoder's; valid) -> (l_s, l_b), and with ``sky`` (the
    neural sky) its cubemap of l_s after them: (l_s, l_b, C_sky)."""

    def __init__(self, sky_encoder: nn.Module, building_encoder: nn.Module, sky: nn.Module | None = None):
        super().__init__()
        self.sky_encoder, self.building_encoder, self.sky = sky_encoder, building_encoder, sky

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, ...]:
        l_s = self.sky_encoder.embed(x[:1], valid)
        l_b = self.building_encoder.embed(x[1:], valid)
        return (l_s, l_b) if self.sky is None else (l_s, l_b, self.sky(l_s))


class _EncodersCall:
    """(photo [1, 3, H, W], sky_mask, static_mask [1, 1, H, W]) -> (l_s, l_b) [1, E] through the
    encoders' graph ``graphed`` (of :class:`_PaddedEncoders`): both encoders' inputs prepared
    eager in one go (the photo under both masks, resized to the longer side ``size``: the
    resize is per image, so the same values as one encoder's at a time), zero-padded to
    ``size`` x ``size``; the valid sizes' device tensors made once per size. Where the graph
    also runs the neural sky, its cubemap waits for :class:`_SkyOfEncoders`."""

    def __init__(self, graphed: Callable, networks: SkyAwareModel):
        self.graphed, self.networks = graphed, networks
        self.size = networks.sky_encoder.input_size
        self._valid: dict[tuple[int, int], torch.Tensor] = {}
        self.sky: tuple[torch.Tensor, torch.Tensor] | None = None  # (l_s, C_sky) of the last call

    def inputs(self, photo: torch.Tensor, sky_mask: torch.Tensor,
               static_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(x [2, 3, size, size], valid [2]): both encoders' inputs, prepared and padded."""
        x = self.networks.sky_encoder.prepare(photo, torch.cat([sky_mask, static_mask]))  # [2, 3, h, w]
        h, w = x.shape[-2:]
        valid = self._valid.get((h, w))
        if valid is None:
            valid = self._valid[h, w] = torch.tensor([h, w], device=photo.device)
        return F.pad(x, (0, self.size - w, 0, self.size - h)), valid

    def __call__(self, photo: torch.Tensor, sky_mask: torch.Tensor,
                 static_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.graphed(*self.inputs(photo, sky_mask, static_mask))
        if len(out) == 3:
            self.sky = (out[0], out[2])
        return out[0], out[1]


class _SkyOfEncoders:
    """The neural sky (l_s -> C_sky) where the encoders' graph runs it: the cubemap of that
    graph's last replay when called with its l_s (once), else the eager module. One graph for
    both parts saves a replay each way and the copies of l_s and its gradient between them."""

    def __init__(self, encoders: _EncodersCall, sky: nn.Module):
        self.encoders, self.eager = encoders, sky

    def __call__(self, l_s: torch.Tensor) -> torch.Tensor:
        held, self.encoders.sky = self.encoders.sky, None
        if held is not None and held[0] is l_s:
            return held[1]
        return self.eager(l_s)


class _PaddedAppearance(nn.Module):
    """The method's appearance of one photo under the sky colour match, on inputs of fixed
    sizes: (x [2, 3, S, S], valid [2]: the encoders' inputs as :class:`_PaddedEncoders` takes
    them; rays [Hc, Wc, 3]: the view's sky rays in the canvas' top left corner, zero past
    them; photo [Hc, Wc, 3] and sky_mask [Hc, Wc]: the photo's columns read and their sky
    mask where they lie in the view, zero elsewhere) -> (l_s, l_b, the cubemap, gain applied,
    [1, 6, 3, L, L], gain [1, 3] (no gradient), level error [1], the sky seen along the rays,
    gain applied, [Hc, Wc, 3], l_sf), the values of :meth:`SkyAwareModel.forward
    <warpsky.models.SkyAwareModel.forward>` to float rounding: the match's sums run over the
    canvas, whose mask is zero past the photo's pixels, and a zero ray looks along a direction
    of its own (:func:`spread_directions`; finite, for pixels nobody reads). With ``tv``, the
    TV loss of the neural sky's implicit cubemap (:func:`warpsky.losses.total_variation`, [])
    after them: a term of the step's loss that depends on the parameters only."""

    def __init__(self, networks: SkyAwareModel, tv: bool = False):
        super().__init__()
        self.encoders = _PaddedEncoders(networks.sky_encoder, networks.building_encoder, networks.sky)
        self.fine_sky = networks.fine_sky
        self.tv = tv
        self.spread: torch.Tensor | None = None  # the canvas' directions for zero rays (forward)

    def forward(self, x: torch.Tensor, valid: torch.Tensor, rays: torch.Tensor, photo: torch.Tensor,
                sky_mask: torch.Tensor) -> tuple[torch.Tensor, ...]:
        l_s, l_b, raw = self.encoders(x, valid)
        # a zero ray (the canvas past the view) looks along a direction of its own: finite, and
        # not one direction for all, whose four texels the lookup's backward would add every
        # such pixel's (zero) gradient into, atomically (a third of the canvas for a landscape
        # view in the canvas of a collection with portrait photos too)
        spread = self.spread
        if spread is None or (spread.shape, spread.device, spread.dtype) != (rays.shape, rays.device, rays.dtype):
            # made at the first (eager) warm-up, a constant of the capture (a GraphedModule keeps
            # its module, so this tensor lives as long as the graphs that read it)
            spread = self.spread = spread_directions(*rays.shape[:2], rays.device, rays.dtype)
        rays = torch.where((rays == 0).all(dim=-1, keepdim=True), spread, rays)
        seen = cubemap_lookup(rays.reshape(-1, 3).float(), raw[0].float(), validate=False).reshape(rays.shape)
        gain, level = sky_match(photo[None], seen[None], sky_mask[None])
        cubemap = raw * gain[:, None, :, None, None].to(raw.dtype)
        l_sf = self.fine_sky(l_s, cubemap) if self.fine_sky is not None else l_s
        out = (l_s, l_b, cubemap, gain, level, seen * gain[0], l_sf)
        return (*out, total_variation(self.encoders.sky.implicit)) if self.tv else out


def spread_directions(height: int, width: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """[height, width, 3] unit directions spread over the sphere (a golden-angle spiral in
    row-major order), made with device ops only: the directions of :class:`_PaddedAppearance`'s
    rays past a view."""
    n = height * width
    i = torch.arange(n, device=device, dtype=dtype)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = (1.0 - z * z).clamp_min(0.0).sqrt()
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))  # the golden angle [rad]
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=-1).reshape(height, width, 3)


class _AppearanceCall:
    """(photo [1, 3, H, w], sky_mask, static_mask [1, 1, H, w], sky_rays [1, H, W, 3], columns)
    -> :class:`~warpsky.models.Appearance` (``sky_seen`` [1, H, W, 3] kept) through the graph
    ``graphed`` of :class:`_PaddedAppearance`, for views of at most ``canvas`` (Hc, Wc) px: the
    encoders' inputs prepared as :class:`_EncodersCall` does, the rays, the photo's columns and
    their sky mask zero-padded into the canvas. One replay each way where eager PyTorch ran the
    encoders, the neural sky, the lookup, the match and the fine sky encoder, about 60 ops
    forward and backward and two replays."""

    def __init__(self, graphed: Callable, networks: SkyAwareModel, canvas: tuple[int, int]):
        self.encoders = _EncodersCall(graphed, networks)
        self.canvas = canvas

    def __call__(self, photo: torch.Tensor, sky_mask: torch.Tensor, static_mask: torch.Tensor,
                 sky_rays: torch.Tensor, columns: slice):
        hc, wc = self.canvas
        h, w = sky_rays.shape[1:3]
        if h > hc or w > wc:
            raise ValueError(f"a view of {h} x {w} px does not fit the appearance graph's canvas of {hc} x {wc}")
        start = range(w)[columns].start if photo.shape[3] else 0
        right = wc - start - photo.shape[3]
        x, valid = self.encoders.inputs(photo, sky_mask, static_mask)
        l_s, l_b, cubemap, gain, level, seen, l_sf, *tv = self.encoders.graphed(
            x, valid, F.pad(sky_rays[0], (0, 0, 0, wc - w, 0, hc - h)),
            F.pad(photo[0].permute(1, 2, 0), (0, 0, start, right, 0, hc - h)),
            F.pad(sky_mask[0, 0], (start, right, 0, hc - h)))
        return Appearance(l_s=l_s, l_b=l_b, l_sf=l_sf, sky_cubemap=cubemap, sky_gain=gain, sky_level=level,
                          sky_seen=seen[:h, :w][None], sky_tv=tv[0] if tv else None)


def capture_parts(networks: SkyAwareModel, warmup: int = 3, canvas: tuple[int, int] | None = None,
                  tv: bool = False) -> dict[str, Callable]:
    """Graphed callables of ``networks``' parts, on its CUDA device, for
    :meth:`SkyAwareModel.parts`: ``"encoders"`` ((photo [1, 3, H, W], sky_mask, static_mask
    [1, 1, H, W]) -> (l_s, l_b)) where the model has photo encoders, ``"sky"`` (l_s [1,
    sky_embedding_dim] -> C_sky [1, 6, 3, L, L]; in the encoders' graph where there is one,
    :class:`_SkyOfEncoders`) and ``"fine_sky"`` ((l_s, C_sky) -> l_sf) where it has them, and
    ``"baked_dc"`` (a :class:`MLPGraphs` of the appearance MLP's bake, whose graph the trainer
    captures, and captures again as the Gaussians grow) where it has the MLP; {} with none of
    them. Given the ``canvas`` (H, W) that holds every training view, a model with photo
    encoders, a neural sky and the sky colour match gets ``"appearance"``
    (:class:`_AppearanceCall`) in place of the first three: all of them, the lookup and the
    match in one graph, and with ``tv`` (the loss's TV term on, and an implicit cubemap) its TV
    as ``Appearance.sky_tv``, its replay checked against the module once
    (:meth:`GraphedModule.check`); where that capture or check fails (RuntimeError), a warning
    and the first three. Each takes one image's inputs; ``warmup`` eager iterations run before
    the capture (no parameter or gradient changes: torch computes them with ``autograd.grad``)."""
    weight = next(networks.parameters(), None)
    if weight is None or not captures_on(weight.device):
        where = weight.device if weight is not None else "no device (no parameters)"
        raise ValueError(f"CUDA graphs need the networks on a CUDA device, they are on {where}")
    like = dict(device=weight.device, dtype=weight.dtype)
    mlp = ({"baked_dc": MLPGraphs(networks.appearance_mlp, (networks.fine_sky_dim, networks.config.embedding_dim))}
           if networks.appearance_mlp is not None else {})
    size = networks.sky_encoder.input_size if networks.photo_encoders else None
    if canvas is not None and networks.photo_encoders and networks.sky is not None and networks.config.sky_colour_match:
        try:
            module = _PaddedAppearance(networks, tv and networks.sky.implicit is not None)
            graphed = GraphedModule(module, _appearance_inputs(size, canvas, weight, seed=0), warmup)
            # the one graph with Warp kernels in it: checked against its module once, on other values
            graphed.check(module, _appearance_inputs(size, canvas, weight, seed=1))
            return {"appearance": _AppearanceCall(graphed, networks, canvas), **mlp}
        except RuntimeError as e:  # the parts' own graphs still spare most of the host time
            warnings.warn(f"CUDA graph capture of the appearance failed ({e}); the encoders, the sky and the fine "
                          "sky encoder get a graph each", RuntimeWarning, stacklevel=2)
    names, parts, samples = [], [], []
    if networks.photo_encoders:  # with the neural sky, in the same graph
        names.append("encoders")
        parts.append(_PaddedEncoders(networks.sky_encoder, networks.building_encoder, networks.sky))
        samples.append((torch.zeros(2, 3, size, size, **like), torch.tensor([size, size], device=weight.device)))
    # l_s has a gradient exactly when photo encoders make it (without them it is [1, 0] zeros)
    grad = networks.photo_encoders
    if networks.sky is not None and not networks.photo_encoders:
        names.append("sky")
        parts.append(networks.sky)
        samples.append((torch.zeros(1, networks.sky_embedding_dim, **like, requires_grad=grad),))
    if networks.fine_sky is not None:
        L = networks.sky.size
        names.append("fine_sky")
        parts.append(networks.fine_sky)
        samples.append((torch.zeros(1, networks.sky_embedding_dim, **like, requires_grad=grad),
                        torch.full((1, 6, 3, L, L), 0.5, **like, requires_grad=True)))
    graphed = {name: GraphedModule(part, sample, warmup) for name, part, sample in zip(names, parts, samples)}
    if "encoders" in graphed:
        graphed["encoders"] = _EncodersCall(graphed["encoders"], networks)
        if networks.sky is not None:
            graphed["sky"] = _SkyOfEncoders(graphed["encoders"], networks.sky)
    return {**graphed, **mlp}


def _appearance_inputs(size: int, canvas: tuple[int, int], like: torch.Tensor,
                       seed: int) -> tuple[torch.Tensor, ...]:
    """Random inputs of :class:`_PaddedAppearance` drawn from ``seed``, the capture's sample
    and, of another seed, :meth:`GraphedModule.check`'s: photos for the encoders of a valid
    size short of ``size`` on one side, rays in the ``canvas`` with the last rows zero (the
    canvas past a view), a photo and a sky mask of about half its pixels, on ``like``'s device
    and dtype."""
    hc, wc = canvas
    g = torch.Generator(like.device).manual_seed(seed)
    opts = dict(generator=g, device=like.device, dtype=like.dtype)
    rays = torch.randn(hc, wc, 3, **opts)
    rays[-max(hc // 4, 1):] = 0.0
    return (torch.rand(2, 3, size, size, **opts), torch.tensor([size, max(size - 5, 1)], device=like.device),
            rays, torch.rand(hc, wc, 3, **opts), (torch.rand(hc, wc, **opts) > 0.5).to(like.dtype))


class _BakedDC(nn.Module):
    """:func:`~warpsky.models.appearance.bake_dc` of the appearance MLP ``mlp`` with fixed
    arguments for a graph: (dc, features, l_sf, l_b), or (dc, l_sf, l_b) without per-Gaussian
    features."""

    def __init__(self, mlp: nn.Module):
        super().__init__()
        self.mlp = mlp

    def forward(self, dc: torch.Tensor, *rest: torch.Tensor) -> torch.Tensor:
        features, l_sf, l_b = rest if self.mlp.feature_dim else (None, *rest)
        return bake_dc(self.mlp, dc, features, l_sf, l_b)


class MLPGraphs:
    """(DC [N, 1, 3], features [N, D] or None, l_sf [1, E1], l_b [1, E2]) -> the DC with the
    appearance MLP ``mlp``'s colour residual baked in (:func:`~warpsky.models.appearance.bake_dc`;
    ``code_dims`` (E1, E2)), for :meth:`SkyAwareModel.parts <warpsky.models.SkyAwareModel.parts>`
    (``"baked_dc"``): through one CUDA graph of ``rows`` >= N rows (the rows past N zero:
    :class:`GraphedModule`'s ``rows``) once captured (:meth:`capture`), else (before it, and for more
    than ``rows``) eager. In the graph with the MLP: the DC colour, the image code and the bake,
    about 6 ops forward and 6 backward that ran eager around it.

    N changes at every refine, so the trainer keeps the graph fitting N (:meth:`fits`), and
    captures at :meth:`capacity` (N) where it does not: steps of a factor sqrt(2), so a run from
    10k to 1M Gaussians captures about 13 times, and a call pads at most 41 % more rows. A new
    capture drops the graph before it and hands its memory pool back to the device
    (``torch.cuda.empty_cache``): graphs captured at each new count and kept took the method's
    1,000-step run to 1,644 MB against 763 without them (H200, 2026-12-25 02:40 UTC)."""

    #: the smallest capacity, rows
    SMALLEST = 4096

    def __init__(self, mlp: nn.Module, code_dims: tuple[int, int], warmup: int = 3):
        if sum(code_dims) != mlp.image_in.in_features:
            raise ValueError(f"code_dims {code_dims} do not add up to the MLP's image code of "
                             f"{mlp.image_in.in_features}")
        self.mlp, self.code_dims, self.warmup = mlp, code_dims, warmup
        self._graph: GraphedModule | None = None
        self.rows: int | None = None  # the graph's capacity
        self.captures = 0

    @property
    def captured(self) -> bool:
        return self._graph is not None

    @classmethod
    def capacity(cls, n: int) -> int:
        """The rows of the graph captured for ``n`` Gaussians: the smallest SMALLEST * sqrt(2)^k
        (rounded up to a multiple of 256) of at least n."""
        rows = cls.SMALLEST
        while rows < n:
            rows = -(-round(rows * math.sqrt(2)) // 256) * 256
        return rows

    def fits(self, n: int) -> bool:
        """Whether the graph serves ``n`` Gaussians as it should: captured, at least n rows, and
        n more than half of them (fewer, after a large prune, wastes the padded work)."""
        return self._graph is not None and self.rows // 2 < n <= self.rows

    def capture(self, n: int) -> None:
        """Capture the graph of ``n`` rows, in place of any before it (its memory handed back
        first). RuntimeError where torch or the driver cannot capture."""
        weight = next(self.mlp.parameters())
        if self._graph is not None:
            self._graph, self.rows = None, None
            if weight.device.type == "cuda":
                torch.cuda.empty_cache()
        like = dict(device=weight.device, dtype=weight.dtype)
        samples = [torch.zeros(n, 1, 3, **like, requires_grad=True)]
        if self.mlp.feature_dim:
            samples.append(torch.zeros(n, self.mlp.feature_dim, **like, requires_grad=True))
        samples += [torch.zeros(1, e, **like, requires_grad=True) for e in self.code_dims]
        rows = (0, 1) if self.mlp.feature_dim else (0,)
        self._graph = GraphedModule(_BakedDC(self.mlp), tuple(samples), self.warmup, rows=rows)
        self.rows = n
        self.captures += 1

    def __call__(self, dc: torch.Tensor, features: torch.Tensor | None, l_sf: torch.Tensor,
                 l_b: torch.Tensor) -> torch.Tensor:
        if self._graph is None or dc.shape[0] > self.rows:
            return bake_dc(self.mlp, dc, features, l_sf, l_b)
        return self._graph(dc, *([features] if self.mlp.feature_dim else []), l_sf, l_b)
