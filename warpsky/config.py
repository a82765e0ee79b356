"""Every default of the sky-aware model and its losses, with the switches of the paper's ablations.

:class:`Config` (= :class:`ModelConfig` + :class:`LossConfig`) round-trips through JSON for run
folders (``Config.to_json`` / ``Config.from_json``; plain ``json``, never ``eval``). Unknown keys and
wrong types raise ``ValueError``. :data:`ABLATIONS` names the switch settings of each ablation of
Wang et al. 2025 ("Look at the Sky"); ``Config().ablation(name)`` applies one.

Loss weights: the total loss is

    L = lambda_l1 * L1 + lambda_ssim * (1 - SSIM) + lambda_opacity * L_o + lambda_tv * TV(T_sky)
        + lambda_md * L_md

(lambda1..lambda5 in that order). The paper's numeric weights could not be found in the sources
available to this project, so these are chosen: lambda1 = 0.8 and lambda2 = 0.2 are 3DGS's L1 /
D-SSIM split; lambda3..lambda5 are small regularisers, to be tuned on real scenes.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of ``warpsky.models.SkyAwareModel``."""

    embedding_dim: int = 32
    """Dimension of the sky and building embeddings l_s, l_b."""
    encoder_input_size: int = 256
    """The masked photo is resized (aspect kept) so that its longer side has this many pixels."""
    encoder_channels: tuple[int, ...] = (16, 32, 64, 64)
    """Output channels of the stride-2 3x3 convolutions of each photo encoder."""
    cubemap_channels: int = 8
    """C: feature channels of the implicit cubemap T_sky."""
    cubemap_size: int = 256
    """L: texels per side of T_sky and of the explicit RGB cubemap C_sky."""
    sky_hidden: int = 64
    """Width of the two hidden layers of the sky MLP (l_s, T_sky texel) -> RGB."""
    direction_freqs: int = 4
    """Frequencies of the direction encoding that replaces T_sky when implicit_cubemap is off."""
    fine_sky_input_size: int = 64
    """Faces of C_sky are resized to this side before the fine sky encoder."""
    fine_sky_channels: tuple[int, ...] = (16, 32, 32)
    """Output channels of the stride-2 convolutions of the fine sky encoder (per face)."""
    fine_sky_dim: int = 32
    """Dimension of the fine sky code; l_sf = concat(l_s, code) has embedding_dim + fine_sky_dim."""
    feature_freqs: int = 4
    """Frequencies of the positional encoding that initialises the per-Gaussian feature F
    (F has 3 + 6 * feature_freqs dimensions)."""
    appearance_hidden: int = 64
    """Width of the two hidden layers of the appearance MLP (colour, F, l_sf, l_b) -> residual."""

    sky_module: bool = True
    """Off: no neural sky (no T_sky, no C_sky, no fine sky encoder); Gaussians model the sky."""
    implicit_cubemap: bool = True
    """Off ("w/o implicit cubemap"): the sky MLP reads an encoding of the texel direction
    instead of the learnable T_sky texel."""
    fine_sky_encoder: bool = True
    """Off: l_sf = l_s (the appearance MLP does not see the explicit cubemap)."""
    gaussian_features: bool = True
    """Off ("w/o feature F"): the appearance MLP reads no per-Gaussian feature."""
    appearance_model: bool = True
    """Off ("masks only"): no photo encoders, no appearance MLP, no per-Gaussian feature F and
    no fine sky encoder; every photo gets the run's one appearance (the photos are not read).
    The sky module, when on, reads no embedding, so it learns one static sky (T_sky and the sky
    MLP); without it the background colour reads none either. The transient masks still exclude
    pixels from the loss. Needs LossConfig.mutual_distillation off (no embeddings to distil)."""

    def __post_init__(self):
        for name in ("embedding_dim", "encoder_input_size", "cubemap_channels", "cubemap_size", "sky_hidden",
                     "fine_sky_input_size", "fine_sky_dim", "appearance_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"ModelConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("direction_freqs", "feature_freqs"):
            if getattr(self, name) < 0:
                raise ValueError(f"ModelConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("encoder_channels", "fine_sky_channels"):
            if not getattr(self, name) or min(getattr(self, name)) < 1:
                raise ValueError(f"ModelConfig.{name} must be a non-empty tuple of positive ints, got {getattr(self, name)}")


@dataclass(frozen=True)
class LossConfig:
    """Weights, constants and switches of ``warpsky.losses.sky_aware_loss``."""

    lambda_l1: float = 0.8
    """lambda1: masked L1 on non-transient pixels."""
    lambda_ssim: float = 0.2
    """lambda2: masked (1 - SSIM) on non-transient pixels."""
    lambda_opacity: float = 0.01
    """lambda3: sky opacity loss L_o = -mean_sky log(1 - (1 - eps) O)."""
    lambda_opaque: float = 0.01
    """Weight of L_o's static half (``opaque_static``): -mean_static log(eps + (1 - eps) O)."""
    lambda_tv: float = 0.01
    """lambda4: seamless total variation of T_sky."""
    lambda_md: float = 0.1
    """lambda5: mutual distillation L1(l_s, l_b), when ``mutual_distillation`` is on."""
    ssim_window: int = 11
    """Gaussian SSIM window (sigma 1.5), odd."""
    opacity_eps: float = 1e-6
    """eps of L_o: bounds it by -log(eps) at O = 1."""

    opaque_static: bool = True
    """Past the paper: L_o also pushes O to 1 on static pixels (its cross-entropy both ways), so
    that the sky behind the Gaussians cannot paint the ground. Off ("w/o opaque static"): the
    paper's L_o, sky pixels only."""
    tv: bool = True
    """Off ("w/o TV"): no TV term."""
    mutual_distillation: bool = False
    """The paper's L_md = lambda5 mean |l_s - l_b|. Off by default (the paper's "w/o mutual
    distillation"): on the generated scene it collapses the building embedding (its spread
    across photos falls to 4e-5 at weight 0.1 and 3e-3 at 0.01, and even with the sky side
    detached: the L1's constant pull outweighs the photometric gradient that reaches l_b), and
    the held-out views lose 1.6 dB (0.1) to 1.9 dB (0.01) on the mean of two seeds;
    docs/results.md. On: ablation
    ``with_mutual_distillation``."""
    pseudo_masks: bool = True
    """Off ("w/o pseudo masks"): the photometric terms supervise every pixel (transient ones
    included); sky and building masks still feed the encoders and L_o."""

    def __post_init__(self):
        for name in ("lambda_l1", "lambda_ssim", "lambda_opacity", "lambda_opaque", "lambda_tv", "lambda_md"):
            if getattr(self, name) < 0:
                raise ValueError(f"LossConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.ssim_window < 1 or self.ssim_window % 2 == 0:
            raise ValueError(f"LossConfig.ssim_window must be odd and positive, got {self.ssim_window}")
        if not 0 < self.opacity_eps < 1:
            raise ValueError(f"LossConfig.opacity_eps must be in (0, 1), got {self.opacity_eps}")


ABLATIONS: dict[str, dict[str, dict[str, bool]]] = {
    "full": {},
    "no_sky_module": {"model": {"sky_module": False}},
    "no_implicit_cubemap": {"model": {"implicit_cubemap": False}},
    "no_fine_sky_encoder": {"model": {"fine_sky_encoder": False}},
    "no_feature": {"model": {"gaussian_features": False}},
    "no_opaque_static": {"loss": {"opaque_static": False}},
    "no_tv": {"loss": {"tv": False}},
    "with_mutual_distillation": {"loss": {"mutual_distillation": True}},
    "no_pseudo_masks": {"loss": {"pseudo_masks": False}},
}


@dataclass(frozen=True)
class Config:
    """The model and loss configuration of one run."""

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def ablation(self, name: str) -> Config:
        """This config with the switches of ablation ``name`` (a key of :data:`ABLATIONS`)."""
        if name not in ABLATIONS:
            raise ValueError(f"name must be one of {sorted(ABLATIONS)}, got {name!r}")
        changes = ABLATIONS[name]
        return Config(
            model=dataclasses.replace(self.model, **changes.get("model", {})),
            loss=dataclasses.replace(self.loss, **changes.get("loss", {})),
        )

    def to_dict(self) -> dict:
        return {"model": dataclasses.asdict(self.model), "loss": dataclasses.asdict(self.loss)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> Config:
        if not isinstance(data, dict) or set(data) - {"model", "loss"}:
            raise ValueError(f"config must be a dict with keys 'model' and 'loss', got {data!r:.200}")
        return cls(model=dataclass_from_json(ModelConfig, data.get("model", {})), loss=dataclass_from_json(LossConfig, data.get("loss", {})))

    @classmethod
    def from_json(cls, text: str) -> Config:
        return cls.from_dict(json.loads(text))


def dataclass_from_json(kind: type, values: dict):
    """An instance of dataclass ``kind`` from JSON values, type-checked field by field."""
    if not isinstance(values, dict):
        raise ValueError(f"{kind.__name__} must be a JSON object, got {values!r:.200}")
    hints = typing.get_type_hints(kind)
    unknown = set(values) - set(hints)
    if unknown:
        raise ValueError(f"unknown {kind.__name__} keys: {sorted(unknown)}")
    out = {}
    for name, value in values.items():
        hint = hints[name]
        if hint is bool:
            ok = isinstance(value, bool)
        elif hint is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif hint is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        else:  # tuple[int, ...]
            ok = isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
            value = tuple(value) if ok else value
        if not ok:
            raise ValueError(f"{kind.__name__}.{name} must be {hint}, got {value!r}")
        out[name] = value
    return kind(**out)
