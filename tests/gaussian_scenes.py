"""Small random Gaussian scenes for the kernel tests, in float32 on a chosen device."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from warpsky.novel.cameras import look_at


@dataclass
class Scene:
    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor
    viewmat: torch.Tensor
    K: torch.Tensor
    width: int
    height: int
    sh_degree: int | None = None
    background: torch.Tensor | None = None
    kwargs: dict = field(default_factory=dict)

    PARAMS = ("means", "quats", "scales", "opacities", "colors", "background")

    def params(self) -> dict[str, torch.Tensor]:
        """The differentiable inputs present in this scene."""
        return {k: getattr(self, k) for k in self.PARAMS if getattr(self, k) is not None}

    def to(self, dtype: torch.dtype, requires_grad: bool = False, device=None) -> "Scene":
        """A copy in ``dtype`` (on ``device``, default: the same) whose differentiable inputs
        are fresh leaves."""
        def conv(t, grad):
            if t is None:
                return None
            t = t.detach().to(device=device or t.device, dtype=dtype)
            return t.requires_grad_() if grad else t
        return Scene(**{k: conv(getattr(self, k), requires_grad and k in self.PARAMS)
                        for k in ("means", "quats", "scales", "opacities", "colors", "viewmat", "K", "background")},
                     width=self.width, height=self.height, sh_degree=self.sh_degree, kwargs=dict(self.kwargs))

    def args(self):
        return (self.means, self.quats, self.scales, self.opacities, self.colors, self.viewmat, self.K, self.width, self.height)

    def options(self):
        return dict(sh_degree=self.sh_degree, background=self.background, **self.kwargs)


def look_at_viewmat(eye, target, up=(0.0, -1.0, 0.0)) -> torch.Tensor:
    """World-to-camera [4,4] float32 (OpenCV axes) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (torch.tensor(v, dtype=torch.float64) for v in (eye, target, up))
    return look_at(eye, target, up).float()


def random_scene(n=40, width=37, height=29, seed=0, sh_degree=None, background=None, device="cpu",
                 scale_range=(0.03, 0.25), spread=0.7) -> Scene:
    """N random Gaussians in front of a camera looking at the origin from about 4 units.

    background: None, "color" ([3]) or "image" ([H,W,3]).
    """
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g) * spread
    quats = torch.randn(n, 4, generator=g)
    lo, hi = scale_range
    scales = lo + (hi - lo) * torch.rand(n, 3, generator=g)
    opacities = 0.05 + 0.9 * torch.rand(n, generator=g)
    if sh_degree is None:
        colors = torch.rand(n, 3, generator=g)
    else:
        colors = 0.4 * torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g)
    viewmat = look_at_viewmat((0.3, -0.4, -4.0), (0.0, 0.0, 0.0))
    f = 1.1 * max(width, height)
    K = torch.tensor([[f, 0.0, 0.47 * width], [0.0, 0.95 * f, 0.53 * height], [0.0, 0.0, 1.0]])
    bg = {None: None, "color": torch.rand(3, generator=g), "image": torch.rand(height, width, 3, generator=g)}[background]
    scene = Scene(means, quats, scales, opacities, colors, viewmat, K, width, height, sh_degree, bg)
    return Scene(**{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in vars(scene).items()})
