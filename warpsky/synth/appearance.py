"""Per-photo appearance of the generated scene: sky and light, and the camera's processing.

Light transport (linear RGB): a surface with albedo a and normal n shows
``a * (ambient + sun * max(0, n . L) * lit)``, L = :data:`warpsky.synth.world.LIGHT_DIR`
(fixed), ``lit`` = 0 in shadow; ``ambient`` and ``sun`` come from the photo's sky. A ray that
hits nothing shows :func:`sky_radiance`. The camera then maps linear radiance x to the pixel
value ``clip(x * 2**exposure_ev * white_balance, 0, 1) ** (1 / gamma)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from .world import LIGHT_DIR, fbm

#: sky presets (linear RGB): zenith colour, horizon colour, sun colour, sun strength.
SKY_PRESETS = {
    "clear": ((0.16, 0.36, 0.85), (0.62, 0.76, 0.95), (1.0, 0.96, 0.88), 1.0),
    "sunset": ((0.22, 0.2, 0.5), (1.0, 0.5, 0.22), (1.0, 0.55, 0.28), 0.8),
    "overcast": ((0.5, 0.52, 0.56), (0.7, 0.71, 0.73), (0.85, 0.85, 0.85), 0.3),
}


@dataclass
class Appearance:
    """Everything that changes between photos except the transients.

    ``exposure_ev``: log2 exposure gain; ``white_balance``: RGB gains (green = 1); ``gamma``: the
    tone curve exponent; ``sky_weights``: mix of SKY_PRESETS (clear, sunset, overcast), sums to
    1; ``sun_elevation``/``sun_azimuth`` (radians) place the sun disc in the sky;
    ``cloud_cover`` in [0,1]; ``cloud_offset`` shifts the cloud pattern (world units).
    """

    exposure_ev: float = 0.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 2.2
    sky_weights: tuple[float, float, float] = (1.0, 0.0, 0.0)
    sun_elevation: float = float(math.asin(LIGHT_DIR[2] / math.sqrt(sum(c * c for c in LIGHT_DIR))))
    sun_azimuth: float = float(math.atan2(LIGHT_DIR[1], LIGHT_DIR[0]))
    cloud_cover: float = 0.3
    cloud_offset: tuple[float, float] = (0.0, 0.0)

    def mixed(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
        """Zenith [3], horizon [3], sun colour [3] and sun strength of the preset mix."""
        w = self.sky_weights
        parts = [SKY_PRESETS[k] for k in ("clear", "sunset", "overcast")]
        zen = sum(wi * torch.tensor(p[0]) for wi, p in zip(w, parts))
        hor = sum(wi * torch.tensor(p[1]) for wi, p in zip(w, parts))
        sun = sum(wi * torch.tensor(p[2]) for wi, p in zip(w, parts))
        strength = sum(wi * p[3] for wi, p in zip(w, parts))
        return zen, hor, sun, float(strength)

    def light(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(sun RGB, ambient RGB) that light the scene, linear, each [3]."""
        zen, hor, sun, strength = self.mixed()
        sun_rgb = sun * strength * (1.0 - 0.7 * self.cloud_cover) * 0.95
        ambient = 0.3 * (0.5 * zen + 0.5 * hor) + 0.15 * self.cloud_cover * hor
        return sun_rgb, ambient

    def to_dict(self) -> dict:
        """JSON-ready parameters, with the derived light (sun_rgb, ambient_rgb) added."""
        d = asdict(self)
        sun_rgb, ambient = self.light()
        d["derived"] = {"sun_rgb": sun_rgb.tolist(), "ambient_rgb": ambient.tolist()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Appearance":
        """Inverse of :meth:`to_dict` (the derived light is recomputed, not read)."""
        keys = ("exposure_ev", "white_balance", "gamma", "sky_weights", "sun_elevation", "sun_azimuth", "cloud_cover", "cloud_offset")
        return cls(**{k: tuple(d[k]) if isinstance(d[k], list) else d[k] for k in keys})


#: the fixed appearance of the truth renders in ``truth/reference/``.
REFERENCE = Appearance()


def sample_appearance(rng: np.random.Generator) -> Appearance:
    """A random photo appearance (strong on purpose: +-0.8 EV, +-25 % white balance, ...)."""
    w = rng.dirichlet((0.7, 0.4, 0.5))
    return Appearance(
        exposure_ev=float(rng.uniform(-0.8, 0.8)),
        white_balance=(float(math.exp(rng.uniform(-0.25, 0.25))), 1.0, float(math.exp(rng.uniform(-0.25, 0.25)))),
        gamma=float(rng.uniform(1.6, 2.8)),
        sky_weights=tuple(float(x) for x in w),
        sun_elevation=float(REFERENCE.sun_elevation + rng.uniform(-0.35, 0.2)),
        sun_azimuth=float(REFERENCE.sun_azimuth + rng.uniform(-0.3, 0.3)),
        cloud_cover=float(rng.uniform(0.0, 0.85)),
        cloud_offset=(float(rng.uniform(-50, 50)), float(rng.uniform(-50, 50))),
    )


def sky_radiance(app: Appearance, d: torch.Tensor) -> torch.Tensor:
    """Linear sky radiance [N,3] seen along unit world directions d [N,3] (z up)."""
    zen, hor, sun, strength = app.mixed()
    up = d[:, 2]
    e = up.clamp(min=0)
    grad = hor + (zen - hor) * torch.sqrt(e)[:, None]
    grad = torch.where((up < 0)[:, None], hor * 0.85, grad)
    # clouds: a noise pattern on a plane above the camera
    s = 1.0 / up.clamp(min=0.05)
    px, py = d[:, 0] * s * 1.5 + app.cloud_offset[0], d[:, 1] * s * 1.5 + app.cloud_offset[1]
    noise = fbm(px, py, octaves=5)
    dens = ((noise - 0.75 + 0.5 * app.cloud_cover) / 0.15).clamp(0, 1) * (up / 0.12).clamp(0, 1)
    cloud_col = hor * 0.5 + sun * strength * 0.6 + 0.1
    # sun disc and glow
    sdir = torch.tensor([math.cos(app.sun_elevation) * math.cos(app.sun_azimuth),
                         math.cos(app.sun_elevation) * math.sin(app.sun_azimuth), math.sin(app.sun_elevation)])
    cosang = (d @ sdir).clamp(-1, 1)
    glow = (torch.exp((cosang - 1) * 2000.0) * 4.0 + torch.exp((cosang - 1) * 12.0) * 0.35) * strength
    sky = grad * (1 - dens[:, None]) + cloud_col * dens[:, None]
    return sky + sun * glow[:, None] * (1 - 0.85 * dens[:, None])


def camera_response(app: Appearance, radiance: torch.Tensor) -> torch.Tensor:
    """Linear radiance [...,3] -> pixel values in [0,1]: exposure, white balance, tone curve."""
    gain = (2.0**app.exposure_ev) * torch.tensor(app.white_balance)
    return (radiance * gain).clamp(0, 1) ** (1.0 / app.gamma)
