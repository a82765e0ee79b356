"""Spherical-harmonics stage: per-Gaussian coefficients -> view-dependent RGB (differentiable)."""

from __future__ import annotations

import torch
import warp as wp

from warpsky.kernels.sh import eval_sh_colors as _sh_kernel

from .interop import on_stream, to_warp, warp_device


class _EvalSH(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, coeffs, viewmat, degree):
        n = means.shape[0]
        dev = means.device
        colors = torch.zeros(n, 3, device=dev)
        inputs = [to_warp(means, wp.vec3), to_warp(coeffs, wp.vec3), to_warp(viewmat.reshape(1, 4, 4), wp.mat44), int(degree)]
        outputs = [to_warp(colors, wp.vec3)]
        if n:
            with on_stream(dev):
                wp.launch(_sh_kernel, dim=n, inputs=inputs, outputs=outputs, device=warp_device(dev))
        ctx.save_for_backward(means, coeffs, viewmat)
        ctx.degree = int(degree)
        ctx.outputs = outputs
        return colors

    @staticmethod
    def backward(ctx, v_colors):
        means, coeffs, viewmat = ctx.saved_tensors
        n = means.shape[0]
        dev = means.device
        v_means = torch.zeros_like(means)
        v_coeffs = torch.zeros_like(coeffs)
        if n:
            vm = to_warp(viewmat.reshape(1, 4, 4), wp.mat44)
            with on_stream(dev):
                wp.launch(
                    _sh_kernel, dim=n,
                    inputs=[to_warp(means, wp.vec3), to_warp(coeffs, wp.vec3), vm, ctx.degree],
                    outputs=ctx.outputs,
                    # no adjoint for the camera (one element all threads would add into atomically)
                    adj_inputs=[to_warp(v_means, wp.vec3), to_warp(v_coeffs, wp.vec3), None, 0],
                    adj_outputs=[to_warp(v_colors.float(), wp.vec3)],
                    adjoint=True, device=warp_device(dev),
                )
        return v_means, v_coeffs, None, None


def eval_sh(means: torch.Tensor, coeffs: torch.Tensor, viewmat: torch.Tensor, degree: int) -> torch.Tensor:
    """RGB [N,3] = max(SH(coeffs[:, :(degree+1)^2]) + 0.5, 0) along the world-space direction
    from the camera centre of ``viewmat`` [4,4] to ``means`` [N,3]; ``coeffs`` [N,K,3] with
    K >= (degree+1)^2. Differentiable w.r.t. means and coeffs."""
    return _EvalSH.apply(means, coeffs, viewmat, degree)
