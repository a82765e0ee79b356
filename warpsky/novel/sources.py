"""Appearance sources: a photo (of the scene or not), interpolated embeddings, an explicit sky.

Photo rule (docs/rendering.md): a photo of the scene (its path, its file name alone when no file of
that name is at hand, or a file of the same name and bytes as a scene photo) uses the scene's own
label map. Any other photo must have the pixel size of one of the scene's photos (``resize=True``
scales it to the scene size of the closest aspect ratio instead), and needs a label map: ``mask`` (a 0/1/2 label PNG of the photo's size), a
segmentation backend (``backend``, as in ``warpsky prepare``), or else the backend that the
scene's prepare.json records (:func:`scene_backend`). It is then loaded like a training photo
(the run's downscale / max_side). A run without appearance modelling (masks only) reads no
photo: every photo gives the run's one appearance (:func:`fixed_appearance`). A photo of the
scene has a camera, so its neural sky is matched to its sky's colour
(ModelConfig.sky_colour_match) and the Gaussians' colour to its static pixels
(ModelConfig.building_colour_match); any other photo has none: the encoders' colours alone.
"""

from __future__ import annotations

import dataclasses
import filecmp
import json
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from warpsky.data.images import image_size, load_image, load_label_map, target_size
from warpsky.data.scene import Scene
from warpsky.model import SplatModel, TrainedRun
from warpsky.models import Appearance
from warpsky.segment.classes import ClassSets, split_masks
from warpsky.skyio import linear_to_srgb, read_cubemap


def scene_index(scene: Scene, photo: str | os.PathLike) -> int | None:
    """Index of the scene view that ``photo`` is (same resolved path, or same name and bytes), else None."""
    path = Path(photo).resolve()
    for v in scene.views:
        if v.image_path.resolve() == path:
            return v.index
    for v in scene.views:
        if v.image_path.name == path.name and filecmp.cmp(v.image_path, path, shallow=False):
            return v.index
    return None


def resolve_photo(scene: Scene, photo: str | os.PathLike) -> Path:
    """``photo`` as a file: the path itself where it is one, else the scene photo of that file
    name (``photo_003.png`` as `warpsky eval` and the scene's split.tsv name them);
    FileNotFoundError naming ``photo`` when it is neither."""
    path = Path(photo)
    if path.is_file():
        return path
    named = [v.image_path for v in scene.views if v.image_path.name == str(photo)]
    if named:
        return named[0]
    raise FileNotFoundError(f"photo {photo} does not exist, and no photo of the scene {scene.root} has that name")


def _scene_size_for(scene: Scene, photo: Path, resize: bool) -> tuple[int, int]:
    """The scene photo size (width, height) that ``photo`` is treated as (see the module doc)."""
    size = image_size(photo)
    sizes = sorted({image_size(v.image_path) for v in scene.views})
    if size in sizes:
        return size
    closest = min(sizes, key=lambda s: abs(np.log(s[0] / s[1]) - np.log(size[0] / size[1])))
    if not resize:
        listed = ", ".join(f"{w}x{h}" for w, h in sizes[:4]) + (f" and {len(sizes) - 4} more" if len(sizes) > 4 else "")
        raise ValueError(f"photo {photo} is {size[0]}x{size[1]} but the scene's photos are {listed}; pass --resize "
                         f"to scale it to {closest[0]}x{closest[1]} (the closest aspect ratio) or crop it to one of those sizes")
    return closest


def scene_backend(scene_root: str | os.PathLike):
    """The pseudo-mask backend that ``scene_root/prepare.json`` records (``warpsky prepare``), or
    None when it records none or the ``masks`` backend (which knows only the scene's own photos).
    ValueError naming the file when the recorded backend cannot be built here."""
    from warpsky.segment.backends import make_backend

    path = Path(scene_root) / "prepare.json"
    spec = json.loads(path.read_text()).get("segmentation") if path.is_file() else None
    if not spec or spec["backend"] == "masks":
        return None
    try:
        return make_backend(spec["backend"], ClassSets.parse(spec["classes"]), model=spec["model"])
    except (ImportError, OSError, ValueError) as exc:
        raise ValueError(f"{path} records the {spec['backend']} backend, which cannot run here ({exc}); pass "
                         "--mask LABELS.png or --backend NAME [--backend-model PATH]") from None


def _label_map(photo: Path, mask: str | os.PathLike | None, backend, scene_root: Path) -> np.ndarray:
    """uint8 [H,W] label map (0 transient, 1 static, 2 sky) of ``photo`` at its own size."""
    size = image_size(photo)
    if mask is not None:
        msize = image_size(mask)
        if msize != size:
            raise ValueError(f"label map {mask} is {msize[0]}x{msize[1]} but photo {photo} is {size[0]}x{size[1]}")
        return load_label_map(mask)
    backend = backend or scene_backend(scene_root)
    if backend is None:
        raise ValueError(f"photo {photo} is not a photo of the scene, so it has no label map in the scene's masks/, "
                         f"and {scene_root / 'prepare.json'} records no segmentation backend: pass --mask LABELS.png "
                         "(0 transient, 1 static, 2 sky, the photo's size) or --backend NAME [--backend-model PATH] "
                         "to segment it as `warpsky prepare` does")
    with Image.open(photo) as im:
        return backend(np.asarray(im.convert("RGB")), photo.name)


@torch.no_grad()
def photo_appearance(run: TrainedRun, photo: str | os.PathLike, mask: str | os.PathLike | None = None,
                     backend=None, resize: bool = False) -> Appearance | None:
    """Appearance of ``photo`` under the model of ``run`` (module doc for the rules); None for a
    baseline run."""
    photo = resolve_photo(run.scene, photo)
    model = run.model
    if model.networks is not None and not model.models_appearance:
        return fixed_appearance(model)
    i = scene_index(run.scene, photo)
    if i is not None:
        return model.view_appearance(run.view(i), colour_match=True)
    if model.networks is None:
        return None
    src = _scene_size_for(run.scene, photo, resize)
    t = run.cfg.train
    size = target_size(*src, t.downscale if t.downscale != 1 else None, t.max_side or None)
    labels = _label_map(photo, mask, backend, Path(run.scene.root))
    labels = np.asarray(Image.fromarray(labels).resize(size, Image.Resampling.NEAREST))
    sky, static, _ = (torch.from_numpy(m).to(model.device, torch.float32) for m in split_masks(labels))
    return model.appearance(load_image(photo, size).to(model.device), sky, static)


def require_embeddings(model: SplatModel) -> None:
    """ValueError unless the model has photo embeddings (for interpolating between photos)."""
    if not model.models_appearance:
        raise ValueError("this run models no appearance (a baseline, or trained with appearance modelling off): "
                         "there are no embeddings to interpolate")


@torch.no_grad()
def fixed_appearance(model: SplatModel, sky_cubemap: torch.Tensor | None = None) -> Appearance:
    """The one appearance of a model with networks but no photo encoders (masks only): l_s [1, 0]
    (the static sky), no l_b; ``sky_cubemap`` [1,6,3,L,L] replaces the neural sky when given."""
    if model.models_appearance or model.networks is None:
        raise ValueError("fixed_appearance is for runs with a model but no photo encoders (appearance modelling off)")
    l_s = torch.zeros(1, model.networks.sky_embedding_dim, device=model.device)
    return model.networks.appearance_from(l_s, None, sky_cubemap=sky_cubemap)


@torch.no_grad()
def interpolate(model: SplatModel, a: Appearance, b: Appearance, steps: int) -> list[Appearance]:
    """``steps`` appearances from ``a`` to ``b``: l_s and l_b = (1 - t) a + t b, t = k / (steps - 1)
    (exactly ``a`` and ``b`` at the ends; :func:`mix`)."""
    if steps < 2:
        raise ValueError(f"--steps must be >= 2, got {steps}")
    require_embeddings(model)
    return [mix(model, a, b, k / (steps - 1)) for k in range(steps)]


@torch.no_grad()
def mix(model: SplatModel, a: Appearance, b: Appearance, t: float) -> Appearance:
    """The appearance of l_s, l_b = (1 - t) a + t b, its sky the neural sky of that l_s, scaled by
    the mix of the two sky colour gains when both photos had one (warpsky.models.sky_gain), and
    the mix of the two building colour fits when both had one (warpsky.models.colour_fit)."""
    both = lambda x, y: (1 - t) * x + t * y if x is not None and y is not None else None  # noqa: E731
    app = model.networks.appearance_from(both(a.l_s, b.l_s), both(a.l_b, b.l_b), sky_gain=both(a.sky_gain, b.sky_gain))
    return dataclasses.replace(app, colour_gain=both(a.colour_gain, b.colour_gain),
                               colour_offset=both(a.colour_offset, b.colour_offset))


def load_sky(path: str | os.PathLike, size: int, layout: str | None = None) -> torch.Tensor:
    """An explicit sky file as the model's cubemap [6,3,size,size]: read in linear light
    (:func:`warpsky.skyio.read_cubemap`), faces resized to ``size`` (bilinear, antialiased) when
    they differ, then sRGB-encoded (values above 1 clip to 1), the photos' value range."""
    cube = torch.from_numpy(read_cubemap(path, layout))
    if cube.shape[-1] != size:
        cube = F.interpolate(cube, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return torch.from_numpy(linear_to_srgb(cube.numpy()))


@torch.no_grad()
def mean_training_embeddings(run: TrainedRun) -> tuple[torch.Tensor, torch.Tensor]:
    """(l_s [1,E], l_b [1,E]): the mean embeddings of the training photos (a neutral appearance)."""
    apps = [run.model.view_appearance(run.view(i)) for i in run.scene.indices("train")]
    return torch.cat([a.l_s for a in apps]).mean(0, keepdim=True), torch.cat([a.l_b for a in apps]).mean(0, keepdim=True)


@torch.no_grad()
def sky_appearance(run: TrainedRun, cubemap: torch.Tensor, base: Appearance | None = None) -> Appearance:
    """Appearance with the explicit sky ``cubemap`` [6,3,L,L] (background and fine sky encoder input),
    embeddings from ``base`` (a photo's) or else the training photos' mean."""
    model = run.model
    if not model.has_sky:
        raise ValueError("this run has no sky module (a baseline or no_sky_module run): --cubemap needs one")
    if not model.models_appearance:
        return fixed_appearance(model, cubemap[None].to(model.device))
    l_s, l_b = (base.l_s, base.l_b) if base is not None else mean_training_embeddings(run)
    return model.networks.appearance_from(l_s, l_b, sky_cubemap=cubemap[None].to(model.device))
