"""The trained scene as one object: Gaussians + sky and appearance networks (:class:`SplatModel`).

A :class:`SplatModel` is what training optimises and what evaluation, rendering, export and
viewers read. It renders a camera under an appearance, and bakes an appearance into plain 3DGS
Gaussians (:class:`Baked`) for exports and fast frames. Both paths compose the image in one
place, :meth:`Baked.render`: over the appearance's sky cubemap, else over its learned background
colour (no sky module), else over black (the plain 3DGS baseline, which has no networks).

Cameras are dicts: ``viewmat`` [4,4] world-to-camera (OpenCV axes: x right, y down, z forward),
``K`` [3,3] pinhole intrinsics in pixels, ``width``, ``height``, and optionally ``pose_delta`` [6], a
differentiable correction of the pose (training-camera refinement: the camera is then
``D @ viewmat``, :mod:`warpsky.camera_pose`); a *view* adds its photo
``image`` [H,W,3] in [0,1] and, for the sky-aware method, its masks ``sky``, ``static``,
``transient`` [H,W] float32 0/1 (:func:`device_view`). Images are the photos' own
(sRGB-encoded 8-bit) values in [0,1].

Gaussian parameters (``SplatModel.params``, the layout of :mod:`warpsky.strategy.ops`, every
entry [N, ...] float32): ``means`` [N,3] world units, ``quats`` [N,4] (w,x,y,z), ``scales``
[N,3] LOG standard deviations, ``opacities`` [N] LOGITS, ``sh0`` [N,1,3] SH DC, ``shN``
[N,K-1,3] higher SH bands (K = (d+1)^2 for the model's largest degree d), and, when the
networks have them, ``features`` [N,D] (the per-Gaussian feature F).

Saved on its own with :meth:`SplatModel.save` / :meth:`SplatModel.load` (a torch file holding
:meth:`SplatModel.state_dict` and the networks' :class:`~warpsky.config.ModelConfig`, written
atomically). A run folder (:mod:`warpsky.run_folder`) opens as a model with :func:`open_model`,
or with its scene and configuration as a :class:`TrainedRun` with :func:`open_run`: never with
the optimisers or the training strategy.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from warpsky.atomic import atomic_target
from warpsky.camera_pose import corrected_inputs, stored_to_world
from warpsky.config import ModelConfig, RunConfig, dataclass_from_json
from warpsky.data.scene import Scene
from warpsky.models import Appearance, SkyAwareModel, colour_fit, compose_sky, pixel_ray_directions
from warpsky.ops.cubemap import cubemap_lookup
from warpsky.render import rasterize
from warpsky.run_folder import RunDir, RunFolderError, load_checkpoint, read_torch_file

#: format version of the files :meth:`SplatModel.save` writes; another is refused.
MODEL_VERSION = 1

#: near plane of the renders, as a fraction of the scene extent: COLMAP worlds have no fixed
#: unit, so the near plane follows the scene (0.01 for an extent of 10, as in 3DGS's usual
#: setting), or a world scaled by 1e-3 would be culled whole.
NEAR_PER_EXTENT = 1e-3


def scene_extent(camera_centres: torch.Tensor) -> float:
    """1.1 x the largest distance of a camera centre [C,3] from their mean (3DGS's
    ``cameras_extent``), world units; 1.0 for a single camera."""
    dist = (camera_centres - camera_centres.mean(0)).norm(dim=1).max().item()
    return 1.1 * dist if dist > 0 else 1.0


def sh_coefficients(params: dict[str, nn.Parameter], degree: int) -> torch.Tensor:
    """SH [N, (degree+1)^2, 3] of the active ``degree``: DC then the first bands of ``shN``."""
    return torch.cat(sh_pair(params, degree), dim=1)


def sh_pair(params: dict[str, nn.Parameter], degree: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(``sh0`` [N, 1, 3], the first (degree+1)^2 - 1 bands of ``shN``): the SH of the active
    ``degree`` unconcatenated; ``shN`` itself at its full degree (no slice, whose backward is a
    zero fill and a copy of all of ``shN``)."""
    bands = (degree + 1) ** 2 - 1
    shN = params["shN"]
    return params["sh0"], shN if bands == shN.shape[1] else shN[:, :bands]


def device_view(item: dict, device: torch.device, masks: bool) -> dict:
    """A scene item (``Scene[i]``) as the view dict the model reads, on ``device``: ``name``,
    ``width``, ``height``, ``image`` [H,W,3], ``viewmat``, ``K``, and with ``masks`` the
    ``sky``, ``static``, ``transient`` masks [H,W] as float32 0/1."""
    v = {k: item[k] for k in ("name", "width", "height")}
    v.update({k: item[k].to(device) for k in ("image", "viewmat", "K")})
    if masks:
        v.update({k: item[k].to(device, torch.float32) for k in ("sky", "static", "transient")})
    return v


@dataclass
class Baked:
    """Gaussians of one appearance, every tensor float32 on one device.

    means [N,3] world units, quats [N,4] (w,x,y,z), scales [N,3] linear, opacities [N] in [0,1],
    sh [N,K,3] baked SH (K = (sh_degree+1)^2), sky [6,3,L,L] the explicit sky cubemap (the photos'
    values in [0,1]) or None (no sky module); background [3] the learned background colour of a
    run without a sky module, or None (with sky None too: black, as plain 3DGS); near_plane in
    world units (the model's, which follows the scene's scale).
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

    def render(self, camera: dict, sky: bool = True, *, jitter: bool = False, generator: torch.Generator | None = None,
               absgrad: bool = False, behind: torch.Tensor | None = None) -> dict:
        """Render ``camera`` (module doc): ``image`` [H,W,3] composed over the sky cubemap or the
        background colour (``sky=False`` or neither: the premultiplied Gaussian colour over
        black), ``rgb`` [H,W,3] the premultiplied Gaussian colour alone, ``alpha`` [H,W,1]
        accumulated opacity, ``meta`` of :func:`warpsky.rasterize`.

        ``jitter`` draws each pixel's sky ray through a uniform point of the pixel (from
        ``generator``, training); ``absgrad`` as in rasterize. ``behind`` [H,W,3]: the sky
        colour behind each pixel, already looked up along this camera's rays (a view's
        :attr:`Appearance.sky_seen <warpsky.models.Appearance.sky_seen>`), composed over in
        place of a lookup (``jitter`` and ``generator`` then unused). No input value checks
        (no host syncs): the cubemap is the sky MLP's or was checked where it was read."""
        w, h = int(camera["width"]), int(camera["height"])
        means, quats, colors, sh_degree, viewmat = self.means, self.quats, self.sh, self.sh_degree, camera["viewmat"]
        if "pose_delta" in camera:  # the scene moved so that the photo's camera sees it as the corrected one does
            means, quats, colors, sh_degree, viewmat = corrected_inputs(means, quats, colors, sh_degree, viewmat,
                                                                        camera["pose_delta"])
        rgb, alpha, meta = rasterize(
            means, quats, self.scales, self.opacities, colors, camera["viewmat"], camera["K"], w, h,
            sh_degree=sh_degree, near_plane=self.near_plane, absgrad=absgrad, validate=False,
        )
        if not sky or (self.sky is None and self.background is None):
            image = rgb
        elif behind is not None:
            image = compose_sky(rgb, alpha, behind)
        elif self.sky is None:
            image = compose_sky(rgb, alpha, self.background.expand_as(rgb))
        else:
            # unnormalised: the lookup reads the direction alone
            rays = pixel_ray_directions(viewmat, camera["K"], w, h, jitter=jitter, generator=generator, unit=False)
            behind = cubemap_lookup(rays.reshape(-1, 3).float(), self.sky, validate=False)
            image = compose_sky(rgb, alpha, behind.reshape(rgb.shape))
        return {"image": image, "rgb": rgb, "alpha": alpha, "meta": meta}

    def detach(self) -> Baked:
        """The same Gaussians and sky, cut from the autograd graph (contiguous SH)."""
        cut = lambda t: t.detach() if t is not None else None  # noqa: E731
        return dataclasses.replace(self, means=cut(self.means), quats=cut(self.quats), scales=cut(self.scales),
                                   opacities=cut(self.opacities), sh=self.sh.detach().contiguous(), sky=cut(self.sky),
                                   background=cut(self.background))


class SplatModel:
    """Gaussians (``params``, module doc) + the networks (``networks``: the sky-aware
    :class:`~warpsky.models.SkyAwareModel`, or None for plain 3DGS), rendered with SH up to
    ``sh_degree`` (the active degree; training raises it) and a near plane of ``near_plane``
    world units. ``params`` is the dict the density-control strategy edits in place."""

    def __init__(self, params: dict[str, nn.Parameter], networks: SkyAwareModel | None, sh_degree: int,
                 near_plane: float):
        self.params, self.networks = params, networks
        self.sh_degree, self.near_plane = int(sh_degree), float(near_plane)

    # ------------------------------------------------------------------ what it is

    @property
    def device(self) -> torch.device:
        return self.params["means"].device

    @property
    def num_gaussians(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def has_sky(self) -> bool:
        """Whether the networks include the neural sky (else: a learned background, or black)."""
        return self.networks is not None and self.networks.sky is not None

    @property
    def models_appearance(self) -> bool:
        """Whether the appearance depends on the photo (False: plain 3DGS, or masks only)."""
        return self.networks is not None and self.networks.photo_encoders

    @property
    def model_config(self) -> ModelConfig | None:
        """The networks' configuration (None: plain 3DGS)."""
        return self.networks.config if self.networks is not None else None

    def named_parameters(self) -> Iterator[tuple[str, nn.Parameter]]:
        """The Gaussian parameters by name, then the networks' (``networks.``-less names)."""
        yield from self.params.items()
        if self.networks is not None:
            yield from self.networks.named_parameters()

    # ------------------------------------------------------------------ appearance, rendering

    def appearance(self, image: torch.Tensor, sky: torch.Tensor, static: torch.Tensor,
                   rays: torch.Tensor | None = None,
                   codes: tuple[torch.Tensor, torch.Tensor | None] | None = None,
                   columns: slice = slice(None)) -> Appearance | None:
        """Appearance of one photo [H,w,3] with its sky and static masks [H,w] (None: plain 3DGS);
        ``rays`` [H,W,3], the world directions of the pixels of its view (its camera known), of
        which the photo is the columns ``columns`` (default all), let the neural sky match the
        photo's sky colour (ModelConfig.sky_colour_match; the sky along them kept as
        ``sky_seen``). ``codes`` (l_s [1, E], l_b [1, E]): these embeddings instead of the
        encoders' (:meth:`SkyAwareModel.forward <warpsky.models.SkyAwareModel.forward>`)."""
        if self.networks is None:
            return None
        as_batch = lambda m: m[None, None]  # noqa: E731  [H,W] -> [1,1,H,W]
        return self.networks(image.permute(2, 0, 1)[None], as_batch(sky), as_batch(static),
                             sky_rays=rays[None] if rays is not None else None, codes=codes, columns=columns)

    def view_appearance(self, view: dict, colour_match: bool = False, columns: slice = slice(None),
                        codes: tuple[torch.Tensor, torch.Tensor | None] | None = None, *, jitter: bool = False,
                        generator: torch.Generator | None = None, keep_sky: bool = False) -> Appearance | None:
        """Appearance of a view's own photo and masks (:func:`device_view`; None: plain 3DGS),
        through its camera's pixel rays, read from the photo's ``columns`` only (default all; the
        NeRF-W half protocol reads the left half, training with ``TrainConfig.appearance_crop`` a
        random window). ``colour_match`` (inference: evaluation, renders under the photo's
        appearance) adds the building colour match where the configuration has it: one more
        render of the view's camera, fitted to the photo on the static pixels of those columns
        (warpsky.models.colour_fit). ``codes`` (l_s [1, E], l_b [1, E]): these embeddings
        instead of the encoders' of the photo (a test-time fit, :mod:`warpsky.appearance_fit`),
        under the sky colour match and building colour match of the same columns.

        The sky colour match looks the sky up along a ray through every pixel of the view (its
        centre, or with ``jitter`` a uniform point drawn from ``generator``, as
        :meth:`render` draws them). With ``keep_sky`` the Appearance keeps that sky, gained, as
        ``sky_seen`` [1, H, W, 3], which a render of this view composes over when given it
        (``render(view, app, behind=app.sky_seen[0])``: one lookup a step, not two; not for a
        view with a ``pose_delta``, whose render's rays are the corrected camera's); else
        ``sky_seen`` is None."""
        if self.networks is None:
            return None
        if view["image"].shape[1] != view["width"]:
            raise ValueError(f"view {view.get('name')!r}: its photo is {view['image'].shape[1]} px wide, the view "
                             f"{view['width']} px; pass the whole view and the columns to read as `columns`")
        seen = {k: view[k][:, columns] for k in ("image", "sky", "static")}
        # unnormalised: the sky colour match only looks the sky up along them
        rays = pixel_ray_directions(view["viewmat"], view["K"], view["width"], view["height"], jitter=jitter,
                                    generator=generator, unit=False)
        app = self.appearance(seen["image"], seen["sky"], seen["static"], rays, codes, columns)
        if app.sky_seen is not None and not keep_sky:
            app = dataclasses.replace(app, sky_seen=None)
        if not (colour_match and self.models_appearance and self.networks.config.building_colour_match):
            return app
        with torch.no_grad():
            out = self.render(view, app)
            rgb, alpha = out["rgb"][None, :, columns], out["alpha"][None, :, columns]
            behind = out["image"][None, :, columns] - rgb
            gain, offset = colour_fit(seen["image"][None], rgb, alpha, behind, seen["static"][None])
        return dataclasses.replace(app, colour_gain=gain, colour_offset=offset)

    def activated(self) -> dict[str, torch.Tensor]:
        """The rasteriser's inputs before any appearance: ``sh`` [N,K,3] of the active degree,
        ``means`` [N,3], ``quats`` [N,4], ``scales`` [N,3] linear (exp of the log-scales),
        ``opacities`` [N] in [0,1] (sigmoid of the logits); differentiable."""
        g = self._activated()
        return {**g, "sh": torch.cat(g["sh"], dim=1)}

    def _activated(self) -> dict:
        """:meth:`activated` with ``sh`` as its pair (:func:`sh_pair`), not yet concatenated."""
        p = self.params
        return {"means": p["means"], "quats": p["quats"], "scales": p["scales"].exp(),
                "opacities": torch.sigmoid(p["opacities"]), "sh": sh_pair(p, self.sh_degree)}

    def _baked(self, appearance: Appearance | None) -> Baked:
        """Baked Gaussians of ``appearance`` (image 0 of it), still in the autograd graph."""
        if (appearance is None) != (self.networks is None):
            raise ValueError("appearance must be None exactly when the model has no networks (plain 3DGS)")
        g = self._activated()
        sky = background = None
        if appearance is None:
            g["sh"] = torch.cat(g["sh"], dim=1)
        else:  # the pair baked and concatenated in one go
            g["sh"] = self.networks.bake_colors(g["sh"], self.params.get("features"), appearance)
            sky = appearance.sky_cubemap[0].float() if appearance.sky_cubemap is not None else None
            background = appearance.background[0].float() if appearance.background is not None else None
        return Baked(**g, sh_degree=self.sh_degree, sky=sky, near_plane=self.near_plane, background=background)

    def render(self, camera: dict, appearance: Appearance | None, *, jitter: bool = False,
               generator: torch.Generator | None = None, absgrad: bool = False,
               behind: torch.Tensor | None = None) -> dict:
        """Render ``camera`` under ``appearance`` (None exactly for plain 3DGS), differentiably:
        ``image`` [H,W,3], ``rgb`` [H,W,3], ``alpha`` [H,W,1], ``meta`` (:meth:`Baked.render`, which also explains
        ``jitter``, ``generator``, ``absgrad`` and ``behind``)."""
        return self._baked(appearance).render(camera, jitter=jitter, generator=generator, absgrad=absgrad,
                                              behind=behind)

    @torch.no_grad()
    def bake(self, appearance: Appearance | None) -> Baked:
        """The Gaussians with ``appearance`` baked into their SH, with its sky or background:
        what exports write and frames render (None exactly for plain 3DGS: its own colours)."""
        return self._baked(appearance).detach()

    # ------------------------------------------------------------------ state, files

    def state_dict(self) -> dict:
        """``params`` (detached copies), ``networks`` (state dict or None), ``sh_degree``,
        ``near_plane``: everything but the networks' configuration."""
        return {"params": {k: p.detach().clone() for k, p in self.params.items()},
                "networks": self.networks.state_dict() if self.networks is not None else None,
                "sh_degree": self.sh_degree, "near_plane": self.near_plane}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (tensors may come from another device); ``sh_degree`` or
        ``near_plane`` None keeps the current value. Networks saved before the learned
        background existed (a sky-less run composed over black) get a black background with a
        zero head, which is what they were trained with."""
        self.params = {k: nn.Parameter(v.to(self.device)) for k, v in state["params"].items()}
        self._load_networks(state["networks"])
        if state.get("sh_degree") is not None:
            self.sh_degree = int(state["sh_degree"])
        if state.get("near_plane") is not None:
            self.near_plane = float(state["near_plane"])

    def _load_networks(self, networks: dict | None) -> None:
        if (networks is None) != (self.networks is None):
            raise ValueError("the saved state and this model differ in having networks (plain 3DGS or not)")
        if self.networks is not None:
            bg = self.networks.background
            if bg is not None and not any(k.startswith("background.") for k in networks):
                networks = {**networks, **{f"background.{k}": torch.zeros_like(v) for k, v in bg.state_dict().items()}}
            self.networks.load_state_dict(networks)

    @classmethod
    def from_state(cls, state: dict, config: ModelConfig | None, device: str | torch.device = "cpu") -> SplatModel:
        """A model from :meth:`state_dict` (``sh_degree`` and ``near_plane`` given) and its
        networks' configuration (None: plain 3DGS), on ``device``."""
        if state.get("sh_degree") is None or state.get("near_plane") is None:
            raise ValueError("the model state lacks sh_degree or near_plane")
        networks = SkyAwareModel(config).to(device) if config is not None else None
        params = {k: nn.Parameter(v.to(device)) for k, v in state["params"].items()}
        model = cls(params, networks, state["sh_degree"], state["near_plane"])
        model._load_networks(state["networks"])
        return model

    def save(self, path: str | os.PathLike) -> None:
        """Write the model to ``path`` (a torch file; temporary name, then renamed)."""
        path = Path(path)
        config = dataclasses.asdict(self.model_config) if self.model_config is not None else None
        with atomic_target(path) as tmp:
            torch.save({"version": MODEL_VERSION, "model_config": config, "model": self.state_dict()}, tmp)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> SplatModel:
        """Read a file written by :meth:`save` onto ``device``; ValueError naming the file when
        it is missing, not a model file or of another format version."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no model file at {path}")
        data = read_torch_file(path, "warpsky model file")
        if not isinstance(data, dict) or not {"version", "model_config", "model"} <= set(data):
            raise ValueError(f"{path} is not a warpsky model file (SplatModel.save)")
        if data["version"] != MODEL_VERSION:
            raise ValueError(f"{path} is model format {data['version']!r}; this warpsky reads {MODEL_VERSION}")
        config = dataclass_from_json(ModelConfig, data["model_config"]) if data["model_config"] is not None else None
        return cls.from_state(data["model"], config, device)


# ---------------------------------------------------------------------------- run folders

def training_extent(scene: Scene) -> float:
    """:func:`scene_extent` of the training cameras of ``scene`` [world units]."""
    return scene_extent(torch.stack([scene.views[i].camera_center for i in scene.indices("train")]))


def scene_near_plane(scene: Scene) -> float:
    """The near plane [world units] of a model trained on ``scene``: NEAR_PER_EXTENT times the
    extent of its training cameras."""
    return NEAR_PER_EXTENT * training_extent(scene)


@dataclass
class TrainedRun:
    """A run folder opened for inference: its folder ``root``, configuration ``cfg``, ``scene``
    (at the training image size, unless opened at another), ``model`` and the checkpoint's ``step`` and ``train_seconds``."""

    root: Path
    cfg: RunConfig
    scene: Scene
    model: SplatModel
    step: int
    train_seconds: float
    pose_corrections: dict[int, torch.Tensor] = field(default_factory=dict)

    def view(self, i: int) -> dict:
        """View ``i`` of the scene on the model's device (:func:`warpsky.model.device_view`), with
        its masks whenever the scene has them (plain 3DGS trains without them, but its held-out
        error is still split by region), and, for a training photo of a run that refined its
        cameras (``TrainConfig.lr_pose``), its learnt correction as ``pose_delta`` [6]."""
        v = device_view(self.scene[i], self.model.device, masks=self.scene.has_masks)
        if i in self.pose_corrections:
            v["pose_delta"] = self.pose_corrections[i].to(self.model.device)
        return v


def pose_corrections(state: dict, scene: Scene) -> dict[int, torch.Tensor]:
    """The learnt camera corrections of a checkpoint's training photos: scene index -> ``pose_delta``
    [6] (rotation vector [rad], translation [world units]; :mod:`warpsky.camera_pose`), empty for
    a run that did not refine its cameras. The checkpoint keeps them as the Trainer learns them,
    one row per training photo in the scene's order with the translation in extents
    (:class:`warpsky.train.poses.PoseRefiner`)."""
    poses = state.get("poses")
    if not poses:
        return {}
    ids = scene.indices("train")
    delta = poses["delta"].detach().to("cpu", torch.float32)
    if delta.shape != (len(ids), 6):
        raise RunFolderError(f"the checkpoint's pose corrections have shape {tuple(delta.shape)}, "
                             f"the scene has {len(ids)} training photos")
    unit = stored_to_world(training_extent(scene))  # the Trainer's extent, so its PoseRefiner.correction
    return {i: delta[row] * unit for row, i in enumerate(ids)}


def _model_from_checkpoint(state: dict, cfg: RunConfig, scene_of, device: str | torch.device) -> SplatModel:
    """The SplatModel of a loaded checkpoint; ``scene_of()`` gives the run's scene when the
    near plane must be computed (format 1)."""
    model = dict(state["model"])
    if model["near_plane"] is None:
        model["near_plane"] = scene_near_plane(scene_of())
    return SplatModel.from_state(model, None if cfg.train.baseline else cfg.model, device)


def open_run(run_dir: str | os.PathLike, device: str | torch.device = "cpu", max_side: int | None = None) -> TrainedRun:
    """The run in ``run_dir`` with its scene and the model of its last checkpoint, on ``device``
    (RunFolderError / SceneError naming the file or folder at fault). The scene's photos come at
    the training size, or with ``max_side`` [px] at that longer side (0: full size; box-filtered as
    for training, never enlarged, intrinsics scaled with them): a common size at which to score runs
    trained at different sizes."""
    run = RunDir(run_dir)
    meta, cfg = run.read_config()
    at = cfg if max_side is None else dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, max_side=max_side,
                                                                                        downscale=1))
    scene = run.open_scene(meta, at)
    state = load_checkpoint(run.checkpoint_path, cfg)
    model = _model_from_checkpoint(state, cfg, lambda: scene, device)
    return TrainedRun(run.root, cfg, scene, model, int(state["step"]), float(state["train_seconds"]),
                      pose_corrections(state, scene))


def open_model(run_dir: str | os.PathLike, device: str | torch.device = "cpu") -> SplatModel:
    """The model of the last checkpoint in ``run_dir``, on ``device``; reads the run's scene only
    for a format 1 checkpoint (to find its near plane)."""
    run = RunDir(run_dir)
    meta, cfg = run.read_config()
    state = load_checkpoint(run.checkpoint_path, cfg)
    return _model_from_checkpoint(state, cfg, lambda: run.open_scene(meta, cfg), device)
