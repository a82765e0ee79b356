"""Training settings (:class:`TrainConfig`), the whole configuration of a run (:class:`RunConfig`)
and the named presets.

A run's configuration is the model and loss configuration of :mod:`warpsky.config` plus a
:class:`TrainConfig`. It is stored as ``RUN_DIR/config.json`` (plain JSON, type-checked on
reading, unknown keys rejected) together with the run format version :data:`RUN_VERSION`.

Learning rates follow 3DGS (Kerbl et al. 2023, ``arguments/__init__.py`` of graphdeco's code):
means 1.6e-4 -> 1.6e-6 (exponential decay over the run) times the scene extent, log-scales
5e-3, quaternions 1e-3, opacity logits 5e-2, SH DC 2.5e-3 and higher SH bands 2.5e-3 / 20. The
per-Gaussian features F, the networks and T_sky have no published values; ours are stated below.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from warpsky.config import Config, LossConfig, ModelConfig, dataclass_from_json
from warpsky.strategy import DefaultStrategy

#: the TrainConfig fields that configure the DefaultStrategy, under the same names.
STRATEGY_FIELDS = ("grow_grad2d", "grow_scale3d", "prune_opa", "prune_scale3d", "refine_start", "refine_stop",
                   "refine_every", "reset_every", "cap_max", "absgrad")

#: version of the run folder format (config.json, checkpoints); a folder with another is refused.
RUN_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    """Everything of a run that is neither the model nor the loss. Steps count iterations (one
    training photo each)."""

    iterations: int = 30_000
    seed: int = 0
    baseline: bool = False
    """Plain 3DGS: no appearance encoders or MLP, no sky, no masks (L1 + D-SSIM on every pixel
    over a black background). Same loop, same densification."""

    # images
    max_side: int = 0
    """Photos are resized so that their longer side has at most this many pixels (0: full size)."""
    downscale: float = 1.0
    """Photos are divided by this factor first (1: none); max_side applies after it."""
    test_every: int = 0
    """Every k-th photo is a test photo; 0: the scene's split.tsv, else every 8th."""

    # Gaussians
    sh_degree: int = 3
    sh_degree_interval: int = 1000
    """The active SH degree rises by one every this many steps, up to sh_degree (3DGS)."""
    init_opacity: float = 0.1
    lr_means: float = 1.6e-4
    lr_means_final: float = 1.6e-6
    """Start and end learning rate of the means, times the scene extent (exponential decay)."""
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacities: float = 5e-2
    lr_sh0: float = 2.5e-3
    lr_shN: float = 2.5e-3 / 20
    lr_features: float = 2.5e-3
    """Per-Gaussian features F (same rate as the SH DC term they sit beside)."""

    # networks
    lr_model: float = 1e-3
    """Encoders, sky MLP, fine sky encoder and appearance MLP (one Adam)."""
    lr_sky_texels: float = 1e-2
    """T_sky, the implicit cubemap (a texture: a larger rate, as for the Gaussians' colours)."""
    lr_model_decay: float = 0.1
    """The networks' and T_sky's rates fall log-linearly to this fraction of themselves at the
    last step (1: constant). At a constant rate the appearance networks kept swinging to the end
    (one photo a step; a 1,600-step run's held-out PSNR went 22.4, 23.3, 22.3, 22.5, 21.8 dB over
    its last five evaluations); decayed to 0.1, the generated scene's held-out views gained 1.2
    to 2.2 dB at 800 steps (docs/results.md)."""

    # density control (warpsky.strategy.DefaultStrategy, whose defaults these are; lengths in
    # scene extents)
    grow_grad2d: float = DefaultStrategy.grow_grad2d
    grow_scale3d: float = DefaultStrategy.grow_scale3d
    prune_opa: float = DefaultStrategy.prune_opa
    prune_scale3d: float = DefaultStrategy.prune_scale3d
    refine_start: int = DefaultStrategy.refine_start
    refine_stop: int = DefaultStrategy.refine_stop
    refine_every: int = DefaultStrategy.refine_every
    reset_every: int = DefaultStrategy.reset_every
    cap_max: int = DefaultStrategy.cap_max
    absgrad: bool = DefaultStrategy.absgrad

    # bookkeeping (0: never)
    log_every: int = 10
    eval_every: int = 5000
    checkpoint_every: int = 5000
    preview_every: int = 5000

    def __post_init__(self):
        for name in ("iterations", "sh_degree_interval", "refine_every", "reset_every", "cap_max"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("seed", "max_side", "test_every", "refine_start", "refine_stop",
                     "log_every", "eval_every", "checkpoint_every", "preview_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"TrainConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"TrainConfig.sh_degree must be in 0..3, got {self.sh_degree}")
        if not 0 < self.init_opacity < 1:
            raise ValueError(f"TrainConfig.init_opacity must be in (0, 1), got {self.init_opacity}")
        if self.downscale <= 0:
            raise ValueError(f"TrainConfig.downscale must be > 0, got {self.downscale}")
        for f in dataclasses.fields(self):
            if f.name.startswith("lr_") and getattr(self, f.name) < 0:
                raise ValueError(f"TrainConfig.{f.name} must be >= 0, got {getattr(self, f.name)}")


@dataclass(frozen=True)
class RunConfig:
    """Model, loss and training configuration of one run."""

    train: TrainConfig = field(default_factory=TrainConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    @property
    def method(self) -> Config:
        return Config(model=self.model, loss=self.loss)

    def replace(self, **train_changes) -> RunConfig:
        """This configuration with some TrainConfig fields changed."""
        return dataclasses.replace(self, train=dataclasses.replace(self.train, **train_changes))

    def with_ablation(self, name: str) -> RunConfig:
        """The switches of ablation ``name`` (a key of ``warpsky.config.ABLATIONS``) applied."""
        cfg = self.method.ablation(name)
        return dataclasses.replace(self, model=cfg.model, loss=cfg.loss)

    def to_dict(self) -> dict:
        return {"train": dataclasses.asdict(self.train), **self.method.to_dict()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        if not isinstance(data, dict) or set(data) - {"train", "model", "loss"}:
            raise ValueError(f"run config must be a dict with keys 'train', 'model', 'loss', got {data!r:.200}")
        method = Config.from_dict({k: data.get(k, {}) for k in ("model", "loss")})
        return cls(train=dataclass_from_json(TrainConfig, data.get("train", {})), model=method.model, loss=method.loss)


def _fast() -> RunConfig:
    """CPU tests and smoke runs: 64 px photos, a few hundred Gaussians, 200 steps, tiny networks."""
    return RunConfig(
        train=TrainConfig(
            iterations=200, max_side=64, sh_degree=1, sh_degree_interval=100,
            lr_means=1.6e-3, lr_means_final=1.6e-5, lr_sh0=1e-2, lr_features=1e-2, lr_opacities=5e-2,
            lr_model=3e-3, lr_sky_texels=3e-2,
            grow_grad2d=0.002, refine_start=40, refine_stop=160, refine_every=40, reset_every=10_000, cap_max=3000,
            log_every=10, eval_every=0, checkpoint_every=0, preview_every=0,
        ),
        model=ModelConfig(
            embedding_dim=16, encoder_input_size=64, encoder_channels=(8, 16, 16), cubemap_channels=4, cubemap_size=16,
            sky_hidden=32, fine_sky_input_size=16, fine_sky_channels=(8, 16), fine_sky_dim=16, appearance_hidden=32,
        ),
    )


def _balanced() -> RunConfig:
    """The recorded CPU runs (2 cores, called ``cpu`` until the presets were renamed): 96 px
    photos, 1000 steps, SH degree 2, 20,000 Gaussians at most, a 32-texel cubemap, small networks;
    the fast preset's raised learning rates (a short schedule), no opacity reset."""
    fast = _fast()
    return dataclasses.replace(
        fast,
        train=dataclasses.replace(
            fast.train, iterations=1000, max_side=96, sh_degree=2, sh_degree_interval=300,
            grow_grad2d=0.001, refine_start=100, refine_stop=800, refine_every=100, cap_max=20_000,
            log_every=20, eval_every=250, checkpoint_every=250, preview_every=250,
        ),
        model=dataclasses.replace(
            fast.model, embedding_dim=32, encoder_input_size=96, encoder_channels=(16, 32, 32, 32), cubemap_channels=8,
            cubemap_size=32, fine_sky_input_size=32, fine_sky_channels=(16, 32), fine_sky_dim=32, appearance_hidden=64,
        ),
    )


#: steps of the quality preset (the number the CPU measurement in docs/tradeoffs.md fits).
QUALITY_ITERATIONS = 3000


def _quality() -> RunConfig:
    """The most of the short-schedule presets, sized for a GPU but still measurable on the CPU:
    128 px photos, QUALITY_ITERATIONS steps, SH degree 3, 100,000 Gaussians at most, a 64-texel
    cubemap, the full-size networks of ModelConfig with encoders on 128 px. Learning rates as
    balanced (still a short schedule); the growth threshold scaled to the image size (the mean
    NDC gradient of a Gaussian falls as 1 / image side: 0.001 x 96 / 128)."""
    balanced = _balanced()
    return dataclasses.replace(
        balanced,
        train=dataclasses.replace(
            balanced.train, iterations=QUALITY_ITERATIONS, max_side=128, sh_degree=3,
            sh_degree_interval=QUALITY_ITERATIONS // 6, grow_grad2d=0.00075,
            refine_start=QUALITY_ITERATIONS // 10, refine_stop=QUALITY_ITERATIONS * 8 // 10,
            refine_every=QUALITY_ITERATIONS // 20, cap_max=100_000,
            eval_every=QUALITY_ITERATIONS // 4, checkpoint_every=QUALITY_ITERATIONS // 4,
            preview_every=QUALITY_ITERATIONS // 4,
        ),
        model=dataclasses.replace(ModelConfig(), encoder_input_size=128, cubemap_size=64),
    )


#: named presets, cheapest first: ``fast`` (CPU tests and ``make demo``), ``balanced`` (the recorded
#: CPU runs), ``quality`` (GPU-sized, still measurable on the CPU), ``default`` (the 3DGS paper
#: schedule: 30,000 steps at full size, full networks, a 256-texel cubemap; GPU only).
PRESETS = {"fast": _fast, "balanced": _balanced, "quality": _quality, "default": RunConfig}


def preset(name: str) -> RunConfig:
    """The RunConfig of preset ``name`` (a key of :data:`PRESETS`)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return PRESETS[name]()
