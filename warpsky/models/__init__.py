"""The sky-aware model (pure torch): encoders, neural sky, fine sky encoder, appearance MLP.

One training step with :class:`SkyAwareModel` ``model`` and Gaussians with SH ``sh`` [N, K, 3]
and features ``F`` [N, D] (a Gaussian parameter, initialised by ``model.init_features(means)``):

    app = model(photo [1,3,H,W], sky_mask [1,1,H,W], static_mask [1,1,H,W])
    sh_baked = model.bake_colors(sh, F, app)                  # plain 3DGS SH for rasterize()
    rgb, alpha, _ = rasterize(..., sh_baked, ..., sh_degree=d)  # rgb premultiplied, no background
    dirs = pixel_ray_directions(viewmat, K, W, H, jitter=True)
    image = compose_sky(rgb, alpha, model.sky_colors(dirs, app))
    # sky module off: compose_sky(rgb, alpha, app.background[0].expand_as(rgb)), a learned colour

Masks only (``ModelConfig.appearance_model`` off): no encoders, no appearance MLP, no F; the
photo is not read, every photo gets the same appearance (l_s is [1, 0]: one static neural sky).

New appearances: ``model(photo, ...)`` on a new photo, ``model.appearance_from(l_s, l_b)`` on
interpolated embeddings, or ``model.appearance_from(l_s, l_b, sky_cubemap=C)`` with an explicit
RGB cubemap C [B, 6, 3, L, L] (e.g. read from an EXR), which the fine sky encoder reads.

Sky colour matching (``ModelConfig.sky_colour_match``): given the ray directions of the photo's
pixels (``model(photo, ..., sky_rays=rays)``, the photo's camera known), the neural sky is scaled
per channel by :func:`sky_gain` so that its mean along the photo's sky pixels is the photo's; the
gain is kept in ``Appearance.sky_gain`` (interpolations mix it with the embeddings).

Building colour matching (``ModelConfig.building_colour_match``, at inference): a render of the
photo's own camera under its appearance gives, by :func:`colour_fit`, a per-channel gain and
offset of the Gaussians' colour that fit the render to the photo on its static pixels
(``Appearance.colour_gain``, ``colour_offset``); :meth:`SkyAwareModel.bake_colors` bakes them into
the SH (:func:`~warpsky.models.appearance.affine_colors`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from typing import Callable, Iterator

import torch
from torch import nn

from warpsky.config import ModelConfig
from warpsky.ops.cubemap import cubemap_lookup
from warpsky.ops.sky_match import GAIN_HALF_PIXELS, GAIN_RANGE, LEVEL_FLOOR, match_terms

from .appearance import (AppearanceMLP, affine_colors, bake_dc, bake_residual, image_code, init_gaussian_features,
                         positional_encoding)
from .compose import LearnedBackground, compose_sky, pixel_ray_directions
from .encoders import FineSkyEncoder, PhotoEncoder
from .encoding import encoding_dim
from .neural_sky import NeuralSky

__all__ = [
    "GAIN_HALF_PIXELS",
    "GAIN_RANGE",
    "LEVEL_FLOOR",
    "Appearance",
    "AppearanceMLP",
    "FineSkyEncoder",
    "LearnedBackground",
    "NeuralSky",
    "PhotoEncoder",
    "SkyAwareModel",
    "compose_sky",
    "init_gaussian_features",
    "pixel_ray_directions",
    "positional_encoding",
    "colour_fit",
    "sky_gain",
    "sky_level_error",
    "sky_match",
]

#: the parts :meth:`SkyAwareModel.parts` can route elsewhere
REPLACEABLE = ("encoders", "sky", "fine_sky", "baked_dc", "appearance")

#: weight of the building colour fit's pull towards gain 1 and offset 0 (about that of 4
#: static pixels of mid grey), and the ranges of its gain and offset.
FIT_RIDGE = 1.0
FIT_GAIN_RANGE = (0.25, 4.0)
FIT_OFFSET_RANGE = (-0.5, 0.5)


def _check_photos(photo: torch.Tensor, sky_mask: torch.Tensor, static_mask: torch.Tensor) -> None:
    """ValueError unless ``photo`` is [B, 3, H, W] and both masks [B, 1, H, W]."""
    if photo.ndim != 4 or photo.shape[1] != 3:
        raise ValueError(f"photo must be [B, 3, H, W], got {tuple(photo.shape)}")
    mask_shape = (photo.shape[0], 1) + tuple(photo.shape[2:])
    for name, m in (("sky_mask", sky_mask), ("static_mask", static_mask)):
        if tuple(m.shape) != mask_shape:
            raise ValueError(f"{name} must be {mask_shape}, got {tuple(m.shape)}")


def _sky_sums(photo: torch.Tensor, predicted: torch.Tensor,
              sky_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(sums [B, 2, 3]: the photo's, then predicted's, over the pixels of ``sky_mask`` [B, H, W];
    their pixel count n [B, 1]) for :func:`sky_match`, in the autograd graph of ``predicted``:
    both images' sums in one product and one sum."""
    w = sky_mask.to(photo.dtype)[..., None]
    both = torch.cat([photo, predicted.to(photo.dtype)], dim=-1)  # [B, H, W, 6]
    return (both * w).sum(dim=(1, 2)).unflatten(-1, (2, 3)), w.sum(dim=(1, 2))


def sky_match(photo: torch.Tensor, predicted: torch.Tensor,
              sky_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(:func:`sky_gain` [B, 3], no gradient; :func:`sky_level_error` [B], differentiable in
    ``predicted``) from one pass over the pixels (arguments as there): the sums in torch, the
    terms from them in one Warp launch each way (:func:`warpsky.ops.sky_match.match_terms`)."""
    return match_terms(*_sky_sums(photo, predicted, sky_mask))


def sky_gain(photo: torch.Tensor, predicted: torch.Tensor, sky_mask: torch.Tensor) -> torch.Tensor:
    """Per-channel gain [B, 3] that makes the mean of ``predicted`` [B, H, W, 3] (the sky along
    the photo's pixel rays) over the pixels of ``sky_mask`` [B, H, W] equal to that of ``photo``
    [B, H, W, 3]: the ratio of the two sums, shrunk towards 1 as n / (n + GAIN_HALF_PIXELS) for n
    sky pixels (1 when there are none) and clamped to GAIN_RANGE. No gradient flows through it."""
    with torch.no_grad():
        return sky_match(photo, predicted, sky_mask)[0]


def sky_level_error(photo: torch.Tensor, predicted: torch.Tensor, sky_mask: torch.Tensor) -> torch.Tensor:
    """[B] how far the neural sky's own level is from the photo's, differentiable in ``predicted``:
    the mean over the channels of log(photo mean / predicted mean)^2 over the pixels of
    ``sky_mask`` [B, H, W] (``photo``, ``predicted`` [B, H, W, 3] as in :func:`sky_gain`), that is
    (log gain)^2 before the gain's shrink and clamp, weighted by the same trust n / (n +
    GAIN_HALF_PIXELS) (0 without sky pixels). Below LEVEL_FLOOR the log of a mean continues as its
    tangent there, so that a black sky gives a large but finite error whose gradient still pulls
    the sky up (a clamp would give it none: the collapsed sky below had texels of 1e-5 to 1e-10).

    Training adds it to the loss (``LossConfig.lambda_sky_level``): the gain takes the level
    away from the photometric loss, so without this term nothing holds the neural sky's level,
    and on the statue it drifted to the sigmoid's saturation (a flat white sky that the gain
    coloured, then black, where the gain's clamp at 8 lost the sky; docs/results.md)."""
    return sky_match(photo, predicted, sky_mask)[1]


@torch.no_grad()
def colour_fit(photo: torch.Tensor, rgb: torch.Tensor, alpha: torch.Tensor, behind: torch.Tensor,
               static_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel (gain [B, 3], offset [B, 3]) of the Gaussians' colour that fit a render to
    ``photo`` [B, H, W, 3] on the pixels of ``static_mask`` [B, H, W]: with the render's
    premultiplied Gaussian colour ``rgb`` [B, H, W, 3], accumulated opacity ``alpha``
    [B, H, W, 1] and what shows through, ``behind`` = (1 - alpha) sky [B, H, W, 3], the least
    squares of photo = gain rgb + offset alpha + behind (what moving every Gaussian's colour c to
    gain c + offset renders), with a ridge pull of FIT_RIDGE towards (1, 0), so that few static
    pixels change little (none: the identity). The gain is clamped to FIT_GAIN_RANGE, the offset
    to FIT_OFFSET_RANGE. No gradient flows through it."""
    w = static_mask.to(torch.float32)[..., None]  # [B, H, W, 1]
    r = rgb.float()
    a = alpha.float().expand_as(r)
    y = photo.float() - behind.float()
    s = lambda u, v: (u * v * w).sum(dim=(1, 2))  # noqa: E731  [B, 3] weighted sums
    srr, sra, saa = s(r, r) + FIT_RIDGE, s(r, a), s(a, a) + FIT_RIDGE
    sry, say = s(r, y) + FIT_RIDGE, s(a, y)  # the ridge's pull: gain 1, offset 0
    det = (srr * saa - sra * sra).clamp_min(1e-12)
    gain = ((saa * sry - sra * say) / det).clamp(*FIT_GAIN_RANGE)
    offset = ((say - sra * gain) / saa).clamp(*FIT_OFFSET_RANGE)
    return gain, offset


@dataclass
class Appearance:
    """The appearance of B images: embeddings and the explicit sky.

    l_s [B, E] sky embedding ([B, 0] without photo encoders: the one static sky), l_b [B, E]
    building embedding (None without photo encoders), l_sf [B, E_sf] fine sky embedding
    (concat(l_s, fine code), or l_s when there is no fine sky encoder), sky_cubemap
    [B, 6, 3, L, L] linear RGB in [0, 1] (None without the sky module), background [B, 3] the
    learned background colour that replaces the sky without a sky module (else None).
    """

    l_s: torch.Tensor
    l_b: torch.Tensor | None
    l_sf: torch.Tensor
    sky_cubemap: torch.Tensor | None
    background: torch.Tensor | None = None
    sky_gain: torch.Tensor | None = None
    """[B, 3] the sky colour match's gain already applied to ``sky_cubemap`` (None: none)."""
    sky_level: torch.Tensor | None = None
    """[B] the neural sky's level error before that gain (:func:`sky_level_error`, in the
    autograd graph; None without the match): a training loss term."""
    colour_gain: torch.Tensor | None = None
    """[B, 3] gain of the Gaussians' colour from the building colour match (None: none)..."""
    colour_offset: torch.Tensor | None = None
    """...and its offset [B, 3] (:func:`colour_fit`; both or neither)."""
    sky_seen: torch.Tensor | None = None
    """[B, H, W, 3] the sky (``sky_cubemap``, the gain applied) along the pixel rays of the
    views the sky colour match read (:meth:`SkyAwareModel.forward`; None: none kept)."""
    sky_tv: torch.Tensor | None = None
    """[] the TV loss of the neural sky's implicit cubemap, where the training step's graph of
    the appearance computed it with the rest (None: the loss computes it)."""


class SkyAwareModel(nn.Module):
    """All learnable parts of the method except the Gaussians themselves (see the module doc)."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        cfg = config or ModelConfig()
        self.config = cfg
        E = cfg.embedding_dim
        self.photo_encoders = cfg.appearance_model
        #: dimension of l_s: 0 without photo encoders (the neural sky is then one static sky)
        self.sky_embedding_dim = E if cfg.appearance_model else 0
        if cfg.appearance_model:
            self.building_encoder = PhotoEncoder(E, cfg.encoder_input_size, cfg.encoder_channels)
            self.sky_encoder = PhotoEncoder(E, cfg.encoder_input_size, cfg.encoder_channels)
        else:
            self.building_encoder = self.sky_encoder = None
        self.sky = (
            NeuralSky(self.sky_embedding_dim, cfg.cubemap_channels, cfg.cubemap_size, cfg.sky_hidden, cfg.implicit_cubemap,
                      cfg.direction_freqs)
            if cfg.sky_module
            else None
        )
        use_fine = cfg.sky_module and cfg.fine_sky_encoder and cfg.appearance_model
        self.fine_sky = FineSkyEncoder(cfg.fine_sky_dim, cfg.fine_sky_input_size, cfg.fine_sky_channels) if use_fine else None
        self.fine_sky_dim = E + cfg.fine_sky_dim if use_fine else self.sky_embedding_dim
        self.feature_dim = encoding_dim(cfg.feature_freqs) if cfg.gaussian_features and cfg.appearance_model else 0
        self.appearance_mlp = (
            AppearanceMLP(self.feature_dim, self.fine_sky_dim + E, cfg.appearance_hidden) if cfg.appearance_model else None
        )
        # registered last: checkpoints from before it list the other parameters in the same order
        self.background = None if cfg.sky_module else LearnedBackground(E if cfg.appearance_model else 0)
        self._replaced: dict[str, Callable[..., torch.Tensor]] = {}  # see parts()

    @contextlib.contextmanager
    def parts(self, replacements: dict[str, Callable[..., torch.Tensor]]) -> Iterator[None]:
        """Within the block, calls of the photo encoders (``"encoders"``: (photo, sky_mask,
        static_mask) -> (l_s, l_b), as in :meth:`encode`), the neural sky (``"sky"``), the fine
        sky encoder (``"fine_sky"``) and the appearance MLP's bake into the DC term
        (``"baked_dc"``: (DC [N, 1, 3], features, l_sf [1, E1], l_b [1, E2]) -> DC, as
        :func:`~warpsky.models.appearance.bake_dc`) go to ``replacements``' callables of the
        same arguments and results (the training step's CUDA graphs, :mod:`warpsky.train.graphs`)
        instead of the modules; the parts not named stay the modules. ``"appearance"`` takes
        :meth:`forward`'s whole work for one photo under the sky colour match from its own
        embeddings: (photo, sky_mask, static_mask, sky_rays, columns) -> Appearance. Outside
        the block, and after it, the modules."""
        unknown = set(replacements) - set(REPLACEABLE)
        if unknown:
            raise ValueError(f"only {', '.join(map(repr, REPLACEABLE))} can be replaced, got {sorted(unknown)}")
        saved, self._replaced = self._replaced, dict(replacements)
        try:
            yield
        finally:
            self._replaced = saved

    def _part(self, name: str, eager: Callable) -> Callable:
        """The callable that runs part ``name`` now: its replacement in :meth:`parts`, else
        ``eager`` (the module, or for ``"encoders"`` the pair of them)."""
        return self._replaced.get(name) or eager

    def _encoders(self, photo: torch.Tensor, sky_mask: torch.Tensor,
                  static_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(l_s, l_b) of the eager photo encoders (:meth:`encode`'s, its inputs checked)."""
        return self.sky_encoder(photo, sky_mask), self.building_encoder(photo, static_mask)

    def encode(self, photo: torch.Tensor, sky_mask: torch.Tensor,
               static_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(l_s [B, E], l_b [B, E]) of photos [B, 3, H, W] (linear RGB in [0, 1]) with their sky
        and static ("building") pseudo masks [B, 1, H, W] (0/1 or soft weights); without the
        photo encoders (ModelConfig.appearance_model off) ([B, 0], None)."""
        _check_photos(photo, sky_mask, static_mask)
        if not self.photo_encoders:
            return photo.new_zeros(photo.shape[0], 0), None
        return self._part("encoders", self._encoders)(photo, sky_mask.to(photo.dtype), static_mask.to(photo.dtype))

    def appearance_from(self, l_s: torch.Tensor, l_b: torch.Tensor | None,
                        sky_cubemap: torch.Tensor | None = None, sky_gain: torch.Tensor | None = None) -> Appearance:
        """Appearance from embeddings l_s [B, sky_embedding_dim], l_b [B, E] (None exactly when the
        model has no photo encoders); the sky is the neural sky of l_s, scaled per channel by
        ``sky_gain`` [B, 3] when given, unless an explicit RGB cubemap [B, 6, 3, L, L] is given
        (then it also feeds the fine sky encoder, and no gain applies); without a sky module the
        learned background colour of l_b."""
        self._check_embeddings(l_s, l_b)
        if sky_cubemap is not None:
            if self.sky is None:
                raise ValueError("sky_cubemap given, but the model has no sky module")
            if sky_cubemap.ndim != 5 or sky_cubemap.shape[:3] != (l_s.shape[0], 6, 3) or sky_cubemap.shape[3] != sky_cubemap.shape[4]:
                raise ValueError(f"sky_cubemap must be [{l_s.shape[0]}, 6, 3, L, L], got {tuple(sky_cubemap.shape)}")
            if not torch.isfinite(sky_cubemap).all():
                raise ValueError("sky_cubemap contains NaN or Inf")
            return self._compose(l_s, l_b, sky_cubemap, None)
        cubemap = self._part("sky", self.sky)(l_s) if self.sky is not None else None
        return self._compose(l_s, l_b, cubemap, sky_gain if cubemap is not None else None)

    def _check_embeddings(self, l_s: torch.Tensor, l_b: torch.Tensor | None) -> None:
        """ValueError unless l_s is [B, sky_embedding_dim] and l_b is None exactly without photo
        encoders."""
        if (l_b is None) == self.photo_encoders:
            raise ValueError("l_b must be None exactly when the model has no photo encoders (appearance_model off)")
        if l_s.ndim != 2 or l_s.shape[1] != self.sky_embedding_dim:
            raise ValueError(f"l_s must be [B, {self.sky_embedding_dim}], got {tuple(l_s.shape)}")

    def _compose(self, l_s: torch.Tensor, l_b: torch.Tensor | None, cubemap: torch.Tensor | None,
                 gain: torch.Tensor | None, sky_level: torch.Tensor | None = None) -> Appearance:
        """The Appearance of checked embeddings and sky cubemap [B, 6, 3, L, L] (None without a
        sky module), the cubemap scaled by ``gain`` [B, 3] first when given; ``sky_level`` [B]
        as :attr:`Appearance.sky_level`."""
        if gain is not None:
            cubemap = cubemap * gain[:, None, :, None, None].to(cubemap.dtype)
        l_sf = self._part("fine_sky", self.fine_sky)(l_s, cubemap) if self.fine_sky is not None else l_s
        background = self.background(l_b, l_s.shape[0]) if self.background is not None else None
        return Appearance(l_s=l_s, l_b=l_b, l_sf=l_sf, sky_cubemap=cubemap, background=background, sky_gain=gain,
                          sky_level=sky_level)

    def forward(self, photo: torch.Tensor, sky_mask: torch.Tensor, static_mask: torch.Tensor,
                sky_rays: torch.Tensor | None = None,
                codes: tuple[torch.Tensor, torch.Tensor | None] | None = None,
                columns: slice = slice(None)) -> Appearance:
        """Appearance of photos [B, 3, H, w] with masks [B, 1, H, w] (see :meth:`encode`);
        ``sky_rays`` [B, H, W, 3], the world directions of the pixels of the photos' views, turn
        on the sky colour match (module doc) where the configuration has it: the photos are the
        views' ``columns`` (default all: w = W), the sky is looked up along every ray, matched
        on those columns, and kept, the gain applied, as :attr:`Appearance.sky_seen` (what a
        render of that view along those rays composes over). ``codes`` (l_s [B,
        sky_embedding_dim], l_b [B, E]): these embeddings instead of the encoders' (a test-time
        fit, :mod:`warpsky.appearance_fit`); the photos are then read by the sky colour match
        only."""
        match = sky_rays is not None and self.sky is not None and self.config.sky_colour_match
        if match:
            b, h = photo.shape[0], photo.shape[2]
            if (sky_rays.ndim != 4 or tuple(sky_rays.shape[:2]) != (b, h) or sky_rays.shape[-1] != 3
                    or len(range(sky_rays.shape[2])[columns]) != photo.shape[3]):
                raise ValueError(f"sky_rays must be [B, H, W, 3] of the photos' views, the photos [{b}, 3, {h}, "
                                 f"{photo.shape[3]}] their columns {columns}; got {tuple(sky_rays.shape)}")
        whole = self._replaced.get("appearance")
        if whole is not None and match and codes is None and photo.shape[0] == 1:
            _check_photos(photo, sky_mask, static_mask)
            return whole(photo, sky_mask, static_mask, sky_rays, columns)
        if codes is None:
            l_s, l_b = self.encode(photo, sky_mask, static_mask)
        else:
            l_s, l_b = codes
            self._check_embeddings(l_s, l_b)
            if l_s.shape[0] != photo.shape[0]:
                raise ValueError(f"codes are of {l_s.shape[0]} images, the photos {photo.shape[0]}")
        if not match:
            return self.appearance_from(l_s, l_b)
        raw = self._part("sky", self.sky)(l_s)
        # [B, H, W, 3]; of one image through views (squeeze: no select's fill in the backward),
        # not a stack of one (a copy)
        one = b == 1
        cubes = (raw.squeeze(0),) if one else raw.unbind(0)
        rays = (sky_rays.squeeze(0),) if one else sky_rays.unbind(0)
        looked = [cubemap_lookup(r.reshape(-1, 3).float(), c.float(), validate=False).reshape(r.shape)
                  for r, c in zip(rays, cubes)]
        seen = looked[0][None] if one else torch.stack(looked)
        predicted = seen if columns == slice(None) else seen[:, :, columns]
        gain, level = sky_match(photo.permute(0, 2, 3, 1), predicted, sky_mask[:, 0])
        return dataclasses.replace(self._compose(l_s, l_b, raw, gain, level), sky_seen=seen * gain[:, None, None, :])

    def init_features(self, means: torch.Tensor) -> torch.Tensor | None:
        """Initial per-Gaussian features F [N, feature_dim] for means [N, 3]; None without F."""
        return init_gaussian_features(means, self.config.feature_freqs) if self.feature_dim else None

    def bake_colors(self, sh: torch.Tensor | tuple[torch.Tensor, torch.Tensor], features: torch.Tensor | None,
                    appearance: Appearance, index: int = 0) -> torch.Tensor:
        """SH [N, K, 3] (or colours [N, 3]) of image ``index`` of ``appearance``, with the MLP's
        colour residual baked into the DC term, then the building colour match's gain and offset
        when the appearance has them: same shape, ready for the rasteriser. The SH may come as
        the pair (DC [N, 1, 3], higher bands [N, K-1, 3]), as training passes them: the DC term
        baked (the part ``"baked_dc"``, :func:`~warpsky.models.appearance.bake_dc`), then one
        concatenation into SH [N, K, 3]. Without the appearance MLP (appearance_model off)
        ``sh`` itself (a pair concatenated)."""
        if self.appearance_mlp is None:
            return torch.cat(sh, dim=1) if isinstance(sh, tuple) else sh
        l_sf, l_b = appearance.l_sf[index:index + 1], appearance.l_b[index:index + 1]  # views, no select
        if isinstance(sh, torch.Tensor) and sh.ndim == 2:  # colours
            baked = bake_residual(sh, self.appearance_mlp(sh, features, image_code(l_sf, l_b)))
        else:
            dc, rest = sh if isinstance(sh, tuple) else (sh[:, :1], sh[:, 1:])
            baked = torch.cat([self._part("baked_dc", self._baked_dc)(dc, features, l_sf, l_b), rest], dim=1)
        if appearance.colour_gain is None:
            return baked
        return affine_colors(baked, appearance.colour_gain[index], appearance.colour_offset[index])

    def _baked_dc(self, dc: torch.Tensor, features: torch.Tensor | None, l_sf: torch.Tensor,
                  l_b: torch.Tensor) -> torch.Tensor:
        """The eager ``"baked_dc"`` part (:meth:`parts`): :func:`~warpsky.models.appearance.bake_dc`
        of the appearance MLP."""
        return bake_dc(self.appearance_mlp, dc, features, l_sf, l_b)

    def sky_colors(self, directions: torch.Tensor, appearance: Appearance, index: int = 0) -> torch.Tensor:
        """Sky colour [..., 3] along world directions [..., 3] for image ``index`` (seamless
        bilinear lookup of its explicit cubemap)."""
        if appearance.sky_cubemap is None:
            raise ValueError("appearance has no sky cubemap (the model has no sky module)")
        if directions.shape[-1] != 3:
            raise ValueError(f"directions must be [..., 3], got {tuple(directions.shape)}")
        flat = directions.reshape(-1, 3).float()
        # the cubemap is the sky MLP's output or was checked by appearance_from; the rays are
        # the caller's: no per-step value check (a host sync) here
        cube = appearance.sky_cubemap[index].float()
        return cubemap_lookup(flat, cube, validate=False).reshape(directions.shape)
