"""Sky / static / transient classes and the mapping from semantic label maps to them.

A pseudo-mask label map is uint8 [H,W] with :data:`TRANSIENT` = 0, :data:`STATIC` = 1,
:data:`SKY` = 2; it is written as a palette PNG so that a viewer shows it in colour
(:data:`PALETTE`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

TRANSIENT, STATIC, SKY = 0, 1, 2
#: names of the three classes, by value.
CLASS_NAMES = ("transient", "static", "sky")
#: display colours (RGB, 0-255) of transient (red), static (grey) and sky (blue).
PALETTE = ((220, 40, 40), (150, 150, 150), (70, 140, 235))

#: ADE20K class names (first word of each), index 0 = "others", as the 151 outputs of the
#: TFLite DeepLabV3 model. Hugging Face ADE20K checkpoints number the same 150 classes from 0
#: ("wall") and carry their own names in ``config.id2label``.
ADE20K_NAMES = (
    'others', 'wall', 'building', 'sky', 'floor', 'tree', 'ceiling', 'road', 'bed', 'windowpane',
    'grass', 'cabinet', 'sidewalk', 'person', 'earth', 'door', 'table', 'mountain', 'plant',
    'curtain', 'chair', 'car', 'water', 'painting', 'sofa', 'shelf', 'house', 'sea', 'mirror',
    'rug', 'field', 'armchair', 'seat', 'fence', 'desk', 'rock', 'wardrobe', 'lamp', 'bathtub',
    'railing', 'cushion', 'base', 'box', 'column', 'signboard', 'chest', 'counter', 'sand', 'sink',
    'skyscraper', 'fireplace', 'refrigerator', 'grandstand', 'path', 'stairs', 'runway', 'case',
    'pool', 'pillow', 'screen', 'stairway', 'river', 'bridge', 'bookcase', 'blind', 'coffee',
    'toilet', 'flower', 'book', 'hill', 'bench', 'countertop', 'stove', 'palm', 'kitchen',
    'computer', 'swivel', 'boat', 'bar', 'arcade', 'hovel', 'bus', 'towel', 'light', 'truck',
    'tower', 'chandelier', 'awning', 'streetlight', 'booth', 'television', 'airplane', 'dirt',
    'apparel', 'pole', 'land', 'bannister', 'escalator', 'ottoman', 'bottle', 'buffet', 'poster',
    'stage', 'van', 'ship', 'fountain', 'conveyer', 'canopy', 'washer', 'plaything', 'swimming',
    'stool', 'barrel', 'basket', 'waterfall', 'tent', 'bag', 'minibike', 'cradle', 'oven', 'ball',
    'food', 'step', 'tank', 'trade', 'microwave', 'pot', 'animal', 'bicycle', 'lake', 'dishwasher',
    'screen', 'blanket', 'sculpture', 'hood', 'sconce', 'vase', 'traffic', 'tray', 'ashcan', 'fan',
    'pier', 'crt', 'plate', 'monitor', 'bulletin', 'shower', 'radiator', 'glass', 'clock', 'flag',
)

#: default static classes: the built scene and the ground and vegetation around it.
DEFAULT_STATIC = frozenset((
    "wall", "building", "floor", "road", "windowpane", "grass", "sidewalk", "earth", "door",
    "mountain", "plant", "tree", "water", "house", "sea", "field", "fence", "rock", "railing",
    "base", "column", "sand", "skyscraper", "grandstand", "path", "stairs", "runway", "stairway",
    "river", "bridge", "hill", "palm", "arcade", "hovel", "tower", "awning", "dirt", "land",
    "bannister", "fountain", "canopy", "step", "waterfall", "lake", "sculpture", "pier", "flower",
))
DEFAULT_SKY = frozenset(("sky",))


@dataclass(frozen=True)
class ClassSets:
    """Which semantic class names count as sky and which as static; all others are transient.

    Names are matched on the first comma-separated word, lower case, so ``"building, edifice"``
    (Hugging Face ADE20K) matches ``"building"``.
    """

    sky: frozenset = DEFAULT_SKY
    static: frozenset = DEFAULT_STATIC

    def __post_init__(self):
        both = set(self.sky) & set(self.static)
        if both:
            raise ValueError(f"classes cannot be both sky and static: {sorted(both)}")

    @classmethod
    def preset(cls, name: str) -> "ClassSets":
        """``"default"`` (ground and trees are static) or ``"paper"`` (static = building only,
        as in Wang et al. 2025: everything outside sky and building is transient)."""
        if name == "default":
            return cls()
        if name == "paper":
            return cls(static=frozenset(("building",)))
        raise ValueError(f"unknown class preset {name!r}; use 'default' or 'paper'")

    @classmethod
    def parse(cls, text: str) -> "ClassSets":
        """Parse ``"default"``, ``"paper"`` or ``"sky=sky;static=building,tree,grass"``."""
        if text in ("default", "paper"):
            return cls.preset(text)
        fields = {}
        for part in text.split(";"):
            key, sep, value = part.partition("=")
            if not sep or key.strip() not in ("sky", "static"):
                raise ValueError(f"class sets must look like 'sky=a,b;static=c,d', got {text!r}")
            fields[key.strip()] = frozenset(v.strip().lower() for v in value.split(",") if v.strip())
        return cls(**fields)


def _key(name: str) -> str:
    return name.split(",")[0].strip().lower()


def lookup_table(id2name: Sequence[str] | Mapping[int, str], classes: ClassSets = ClassSets()) -> np.ndarray:
    """uint8 [num_ids] mapping each semantic id to TRANSIENT, STATIC or SKY."""
    items = dict(enumerate(id2name)) if not isinstance(id2name, Mapping) else {int(k): v for k, v in id2name.items()}
    table = np.full(max(items) + 1, TRANSIENT, dtype=np.uint8)
    sky = {_key(n) for n in classes.sky}
    static = {_key(n) for n in classes.static}
    for i, name in items.items():
        k = _key(name)
        table[i] = SKY if k in sky else STATIC if k in static else TRANSIENT
    return table


def classify(label_ids: np.ndarray, id2name: Sequence[str] | Mapping[int, str], classes: ClassSets = ClassSets()) -> np.ndarray:
    """Semantic ids [H,W] (any int dtype) -> uint8 [H,W] of TRANSIENT / STATIC / SKY."""
    table = lookup_table(id2name, classes)
    ids = np.asarray(label_ids)
    if ids.size and (ids.min() < 0 or ids.max() >= len(table)):
        raise ValueError(f"label ids span [{ids.min()}, {ids.max()}] but the label set has {len(table)} names")
    return table[ids]


def check_label_map(label_map: np.ndarray) -> np.ndarray:
    """``label_map`` as a uint8 [H,W] pseudo-mask label map; a clear error for another shape or a
    value other than 0, 1, 2."""
    lm = np.asarray(label_map)
    if lm.ndim != 2:
        raise ValueError(f"a label map is [H,W], got shape {lm.shape}")
    if lm.size and lm.max() > SKY:
        raise ValueError(f"a pseudo-mask label map holds 0, 1, 2; found {int(lm.max())}")
    return lm


def split_masks(label_map: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uint8 [H,W] pseudo-mask label map -> bool masks (sky, static, transient), each [H,W]."""
    lm = check_label_map(label_map)
    return lm == SKY, lm == STATIC, lm == TRANSIENT


def colorize(label_map: np.ndarray) -> np.ndarray:
    """uint8 [H,W] label map -> uint8 [H,W,3] RGB in :data:`PALETTE` colours."""
    return np.asarray(PALETTE, dtype=np.uint8)[np.asarray(label_map)]


def save_label_map(path, label_map: np.ndarray) -> None:
    """Write a uint8 [H,W] pseudo-mask label map as a palette PNG (atomically); ValueError for a
    value other than 0, 1, 2 (the 3-colour palette's 2-bit PNG would keep only its low bits)."""
    from PIL import Image

    from ..png import save_png

    im = Image.fromarray(check_label_map(np.asarray(label_map, dtype=np.uint8)), mode="P")
    im.putpalette([c for rgb in PALETTE for c in rgb])
    save_png(path, im)
