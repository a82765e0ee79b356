"""Pseudo-mask backends, chosen by name: ``deeplab-ade20k``, ``transformers``, ``masks``.

Every backend is a callable ``backend(image, name) -> uint8 [H,W]`` label map (0 transient,
1 static, 2 sky) at the photo's size; ``image`` is uint8 [H,W,3] RGB and ``name`` the photo's
name in the scene (used by the ``masks`` backend to find its file). The semantic backends also
have ``semantic(image) -> int64 [H,W]`` class ids and ``id2name``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np
from PIL import Image

from .classes import ADE20K_NAMES, SKY, STATIC, TRANSIENT, ClassSets, classify

#: file name of the TFLite DeepLabV3-MobileNetV2 ADE20K model.
DEEPLAB_FILE = "deeplabv3_mnv2_ade20k_default_1.tflite"
#: side of the square input of that model.
DEEPLAB_SIDE = 513
#: environment variable naming a folder of model files.
MODEL_DIR_ENV = "WARPSKY_MODEL_DIR"

BACKENDS = ("deeplab-ade20k", "transformers", "masks")


def model_cache_dirs() -> list[Path]:
    """Folders searched for model files: ``$WARPSKY_MODEL_DIR``, then ``~/.cache/warpsky/models``."""
    dirs = []
    if os.environ.get(MODEL_DIR_ENV):
        dirs.append(Path(os.environ[MODEL_DIR_ENV]))
    dirs.append(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "warpsky" / "models")
    return dirs


def find_deeplab_model(path: str | os.PathLike | None = None) -> Path:
    """The TFLite model file: ``path`` (a file, or a folder holding it) or the cache folders."""
    candidates = []
    if path is not None:
        path = Path(path)
        candidates.append(path / DEEPLAB_FILE if path.is_dir() else path)
        if candidates[0].is_file():
            return candidates[0]
        raise FileNotFoundError(f"DeepLab model {candidates[0]} does not exist")
    for d in model_cache_dirs():
        if (d / DEEPLAB_FILE).is_file():
            return d / DEEPLAB_FILE
        candidates.append(d / DEEPLAB_FILE)
    raise FileNotFoundError(
        f"no {DEEPLAB_FILE} found (looked at {', '.join(map(str, candidates))}). Put the TFLite "
        f"DeepLabV3-MobileNetV2 ADE20K model in one of those folders, set {MODEL_DIR_ENV}, or pass "
        "its path (--model)."
    )


class _Semantic:
    """Shared part of the semantic backends: class ids -> sky/static/transient."""

    id2name: Mapping[int, str]

    def __init__(self, classes: ClassSets):
        self.classes = classes

    def semantic(self, image: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, image: np.ndarray, name: str = "") -> np.ndarray:
        return classify(self.semantic(_check_image(image)), self.id2name, self.classes)


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"a photo for segmentation is uint8 [H,W,3], got {image.dtype} {image.shape}")
    return image


class DeepLabADE20K(_Semantic):
    """TFLite DeepLabV3-MobileNetV2 on ADE20K (151 classes, 0 = others) via ai-edge-litert.

    The photo is scaled so that its long side is 513 px, padded to 513x513 with the value 0
    (input range [-1, 1]), segmented, and the label map is cropped and resized back (nearest).
    """

    id2name = dict(enumerate(ADE20K_NAMES))

    def __init__(self, classes: ClassSets = ClassSets(), model: str | os.PathLike | None = None, num_threads: int | None = None):
        super().__init__(classes)
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as exc:
            raise ImportError("the deeplab-ade20k backend needs ai-edge-litert: pip install 'warpsky[deeplab]'") from exc
        self.model_path = find_deeplab_model(model)
        self._interp = Interpreter(model_path=str(self.model_path), num_threads=num_threads or os.cpu_count())
        self._interp.allocate_tensors()
        inp = self._interp.get_input_details()[0]
        if tuple(inp["shape"]) != (1, DEEPLAB_SIDE, DEEPLAB_SIDE, 3):
            raise ValueError(f"{self.model_path}: expected input 1x513x513x3, the model has {tuple(inp['shape'])}")
        self._in = inp["index"]
        self._out = self._interp.get_output_details()[0]["index"]

    def semantic(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        s = DEEPLAB_SIDE / max(h, w)
        sw, sh = max(1, round(w * s)), max(1, round(h * s))
        small = np.asarray(Image.fromarray(image).resize((sw, sh), Image.Resampling.BILINEAR), dtype=np.float32)
        x = np.zeros((1, DEEPLAB_SIDE, DEEPLAB_SIDE, 3), np.float32)
        x[0, :sh, :sw] = small / 127.5 - 1.0
        self._interp.set_tensor(self._in, x)
        self._interp.invoke()
        ids = self._interp.get_tensor(self._out)[0, :sh, :sw].argmax(-1).astype(np.uint8)
        return np.asarray(Image.fromarray(ids).resize((w, h), Image.Resampling.NEAREST)).astype(np.int64)


class TransformersSegmenter(_Semantic):
    """A Hugging Face semantic-segmentation model (``AutoModelForSemanticSegmentation``:
    SegFormer, UperNet, BEiT, DPT, ... fine-tuned on ADE20K).

    ``checkpoint``: a hub name (e.g. ``nvidia/segformer-b0-finetuned-ade-512-512``) or a local
    folder holding the model and its image processor. Class names come from
    ``model.config.id2label``.
    """

    def __init__(self, classes: ClassSets = ClassSets(), checkpoint: str | os.PathLike | None = None, device: str = "cpu"):
        super().__init__(classes)
        if checkpoint is None:
            raise ValueError("the transformers backend needs a checkpoint (--model NAME_OR_FOLDER)")
        try:
            from transformers import AutoImageProcessor, AutoModelForSemanticSegmentation
        except ImportError as exc:
            raise ImportError("the transformers backend needs transformers: pip install 'warpsky[hf]'") from exc
        self.processor = AutoImageProcessor.from_pretrained(checkpoint)
        self.model = AutoModelForSemanticSegmentation.from_pretrained(checkpoint)
        self.model.eval().to(device)
        self.device = device
        self.id2name = {int(k): v for k, v in self.model.config.id2label.items()}

    def semantic(self, image: np.ndarray) -> np.ndarray:
        import torch

        inputs = self.processor(images=image, return_tensors="pt").to(self.device)
        with torch.no_grad():
            outputs = self.model(**inputs)
        seg = self.processor.post_process_semantic_segmentation(outputs, target_sizes=[image.shape[:2]])[0]
        return seg.cpu().numpy().astype(np.int64)


class MaskFolder:
    """Label maps or binary masks made elsewhere, one per photo, found by the photo's stem.

    ``format``: ``pseudo`` (0 transient, 1 static, 2 sky, as warpsky writes them), ``ade20k``
    (ADE20K ids with 0 = others, mapped through the class sets) or ``sky-binary`` (non-zero =
    sky, zero = static; no transients). Masks of another size are resized (nearest).
    """

    FORMATS = ("pseudo", "ade20k", "sky-binary")

    def __init__(self, classes: ClassSets = ClassSets(), folder: str | os.PathLike | None = None, format: str = "pseudo"):
        if folder is None or not Path(folder).is_dir():
            raise FileNotFoundError(f"the masks backend needs a folder of label maps (--model DIR), got {folder}")
        if format not in self.FORMATS:
            raise ValueError(f"mask format must be one of {self.FORMATS}, got {format!r}")
        self.folder, self.format, self.classes = Path(folder), format, classes
        self._by_stem = {}
        for p in sorted(self.folder.rglob("*")):
            if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
                self._by_stem.setdefault(str(p.relative_to(self.folder).with_suffix("")), p)

    def __call__(self, image: np.ndarray, name: str) -> np.ndarray:
        h, w = _check_image(image).shape[:2]
        stem = str(Path(name).with_suffix(""))
        path = self._by_stem.get(stem)
        if path is None:
            raise FileNotFoundError(f"no mask for photo {name} in {self.folder} (looked for {stem}.png/.jpg)")
        with Image.open(path) as im:
            im = im.convert("L") if im.mode not in ("L", "P", "1") else im
            if im.size != (w, h):
                im = im.resize((w, h), Image.Resampling.NEAREST)
            m = np.asarray(im).astype(np.int64)
        if self.format == "sky-binary":
            return np.where(m > 127 if m.max() > 1 else m > 0, SKY, STATIC).astype(np.uint8)
        if self.format == "ade20k":
            return classify(m, ADE20K_NAMES, self.classes)
        if m.max() > SKY:
            raise ValueError(f"{path} holds value {m.max()}; a pseudo label map holds {TRANSIENT}, {STATIC}, {SKY}")
        return m.astype(np.uint8)


def make_backend(name: str, classes: ClassSets = ClassSets(), model: str | os.PathLike | None = None, **options):
    """Build a backend by name. ``model``: the TFLite file/folder (deeplab-ade20k), the
    checkpoint (transformers) or the mask folder (masks)."""
    if name == "deeplab-ade20k":
        return DeepLabADE20K(classes, model=model, **options)
    if name == "transformers":
        return TransformersSegmenter(classes, checkpoint=model, **options)
    if name == "masks":
        return MaskFolder(classes, folder=model, **options)
    raise ValueError(f"unknown segmentation backend {name!r}; choose one of {', '.join(BACKENDS)}")
