"""Baked Gaussians: one appearance's colours folded into plain 3DGS SH, rendered with its sky
(or, without a sky module, over its learned background colour).

Baking runs the appearance MLP once; each frame then only rasterises (plus a cubemap lookup for
the sky), which is what the renderer's FPS measures (``tools/bench_render.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from warpsky.models import Appearance, compose_sky, pixel_ray_directions
from warpsky.ops.cubemap import cubemap_lookup
from warpsky.render import rasterize
from warpsky.train.gaussians import sh_coefficients
from warpsky.train.loop import Trainer


@dataclass
class Baked:
    """Gaussians of one appearance, every tensor float32 on one device.

    means [N,3] world units, quats [N,4] (w,x,y,z), scales [N,3] linear, opacities [N] in [0,1],
    sh [N,K,3] baked SH (K = (sh_degree+1)^2), sky [6,3,L,L] the explicit sky cubemap (the photos'
    values in [0,1]) or None (no sky module); background [3] the learned background colour of a
    run without a sky module, or None (with sky None too: black, as plain 3DGS); near_plane in
    world units (the trainer's, which follows the scene's scale).
    """

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    sh: torch.Tensor
    sh_degree: int
    sky: torch.Tensor | None
    near_plane: float = 0.01
    background: torch.Tensor | None = None

    def render(self, view: dict, sky: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """(image [H,W,3], alpha [H,W,1]) of ``view`` (``viewmat`` [4,4], ``K`` [3,3], ``width``,
        ``height``) composed over the sky or the background colour; ``sky=False`` or neither:
        the premultiplied Gaussian colour over black."""
        w, h = int(view["width"]), int(view["height"])
        rgb, alpha, _ = rasterize(self.means, self.quats, self.scales, self.opacities, self.sh, view["viewmat"],
                                  view["K"], w, h, sh_degree=self.sh_degree, near_plane=self.near_plane, validate=False)
        if not sky or (self.sky is None and self.background is None):
            return rgb, alpha
        if self.sky is None:
            return compose_sky(rgb, alpha, self.background.expand_as(rgb)), alpha
        rays = pixel_ray_directions(view["viewmat"], view["K"], w, h)
        background = cubemap_lookup(rays.reshape(-1, 3).float(), self.sky.contiguous()).reshape(rgb.shape)
        return compose_sky(rgb, alpha, background), alpha


@torch.no_grad()
def bake(trainer: Trainer, appearance: Appearance | None) -> Baked:
    """The trainer's Gaussians with ``appearance`` baked in (None: a baseline run's own colours)."""
    p, d = trainer.params, trainer.sh_degree
    sh = sh_coefficients(p, d)
    if appearance is not None:
        sh = trainer.model.bake_colors(sh, p.get("features"), appearance)
    first = lambda t: t[0].float() if t is not None else None  # noqa: E731  image 0 of [B, ...]
    sky, background = (first(appearance.sky_cubemap), first(appearance.background)) if appearance is not None else (None, None)
    return Baked(means=p["means"].detach(), quats=p["quats"].detach(), scales=p["scales"].detach().exp(),
                 opacities=torch.sigmoid(p["opacities"].detach()), sh=sh.detach().contiguous(), sh_degree=d, sky=sky,
                 near_plane=trainer.near_plane, background=background)
