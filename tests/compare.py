"""Warp rasteriser against the float64 brute-force twin: forward values and gradients."""

from __future__ import annotations

import torch

import warpsky
from warpsky import reference

from gaussian_scenes import Scene


def render_both(scene: Scene, seed: int = 123, with_depth: bool = True):
    """Render ``scene`` with warpsky (float32) and the reference (float64, CPU), backpropagate
    the same random cotangent through rgb, alpha and (unless ``with_depth`` is False, which
    leaves the depth output out of the loss) depth, and return both sets of outputs and
    gradients as float64 CPU tensors: (out_warp, out_ref, grads_warp, grads_ref, meta)."""
    sw = scene.to(torch.float32, requires_grad=True)
    rgb, alpha, meta = warpsky.rasterize(*sw.args(), **sw.options())
    sr = scene.to(torch.float64, requires_grad=True, device="cpu")
    kw = {k: v for k, v in sr.options().items() if k not in ("tile_size", "absgrad", "validate")}
    r_rgb, r_alpha, r_depth = reference.rasterize(*sr.args(), **kw)
    g = torch.Generator().manual_seed(seed)
    cot = [torch.randn(t.shape, generator=g, dtype=torch.float64) for t in (r_rgb, r_alpha, r_depth)]
    out_w = (rgb, alpha, meta["depth"])
    used = 3 if with_depth else 2
    loss_w = sum((o * c.to(o.device, torch.float32)).sum() for o, c in zip(out_w[:used], cot))
    loss_r = sum((o * c).sum() for o, c in zip((r_rgb, r_alpha, r_depth)[:used], cot))
    params_w, params_r = sw.params(), sr.params()
    grads_w = dict(zip(params_w, torch.autograd.grad(loss_w, list(params_w.values()), allow_unused=True)))
    grads_r = dict(zip(params_r, torch.autograd.grad(loss_r, list(params_r.values()), allow_unused=True)))
    f64 = lambda t: torch.zeros(()) if t is None else t.detach().double().cpu()  # noqa: E731
    return ([f64(o) for o in out_w], [f64(o) for o in (r_rgb, r_alpha, r_depth)],
            {k: f64(v) for k, v in grads_w.items()}, {k: f64(v) for k, v in grads_r.items()}, meta)


def assert_forward_close(out_w, out_r, atol=1e-4):
    for name, a, b in zip(("rgb", "alpha", "depth"), out_w, out_r):
        scale = 1.0 if name != "depth" else max(1.0, float(b.abs().max()))
        err = float((a - b).abs().max())
        assert err < atol * scale, f"{name}: max abs error {err:.3g} >= {atol * scale:.3g}"


def assert_grads_close(grads_w, grads_r, rtol=1e-3):
    """Relative error of each gradient's norm, then per Gaussian (row), so that one missing
    atomic add cannot hide under the norm of the rest."""
    assert grads_w.keys() == grads_r.keys()
    for name in grads_r:
        gw, gr = grads_w[name], grads_r[name]
        ref_norm = float(gr.norm())
        assert ref_norm > 0, f"{name}: the reference gradient is zero, the test scene tests nothing"
        rel = float((gw - gr).norm()) / ref_norm
        assert rel < rtol, f"{name}: relative gradient error {rel:.3g} >= {rtol}"
        if name == "background":
            continue
        rows_w, rows_r = gw.reshape(gw.shape[0], -1), gr.reshape(gr.shape[0], -1)
        row_err = (rows_w - rows_r).norm(dim=1)
        bound = rtol * rows_r.norm(dim=1) + 1e-6 * float(rows_r.norm(dim=1).max())
        bad = torch.nonzero(row_err > bound).flatten()
        assert bad.numel() == 0, (f"{name}: Gaussians {bad[:10].tolist()} have gradient errors "
                                  f"{row_err[bad[:10]].tolist()} above {bound[bad[:10]].tolist()}")
