"""Structure from motion of unposed photos with pycolmap on the CPU.

Feature extraction (SIFT), matching (exhaustive for small sets, vocabulary-tree retrieval for
large ones) and incremental mapping; the largest model is kept.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

from tqdm import tqdm

from ..signals import signal_handler
from .colmap import import_pycolmap
from .scene import IMAGE_SUFFIXES

#: photo sets up to this size are matched exhaustively (all pairs); larger ones by retrieval.
EXHAUSTIVE_MAX = 150
#: COLMAP 4's default vocabulary tree (faiss format). pycolmap would download it itself, but
#: offline that download aborts the whole process, so warpsky looks for a local copy first.
VOCAB_TREE_URL = "https://github.com/colmap/colmap/releases/download/3.11.1/vocab_tree_faiss_flickr100K_words256K.bin"


class SfMError(RuntimeError):
    """Structure from motion failed (no photos, no model)."""


def list_photos(image_dir: str | os.PathLike) -> list[str]:
    """Photo names (relative paths, sorted) under ``image_dir``."""
    image_dir = Path(image_dir)
    if not image_dir.is_dir():
        raise SfMError(f"photo folder {image_dir} does not exist")
    names = sorted(str(p.relative_to(image_dir)) for p in image_dir.rglob("*") if p.suffix in IMAGE_SUFFIXES and p.is_file())
    if not names:
        raise SfMError(f"{image_dir} holds no photos ({', '.join(IMAGE_SUFFIXES)})")
    return names


@signal_handler(signal.SIG_DFL, signal.SIGTERM)  # SfM's C++ calls: see run_sfm's doc
def run_sfm(
    image_dir: str | os.PathLike,
    work_dir: str | os.PathLike,
    max_image_size: int = 1600,
    matcher: str = "auto",
    vocab_tree: str | os.PathLike | None = None,
    num_threads: int = -1,
    seed: int = 0,
    names: list[str] | None = None,
):
    """Pose the photos in ``image_dir`` (``names``: only these, relative to it; default all of
    :func:`list_photos`); returns the largest ``pycolmap.Reconstruction``.

    ``work_dir`` receives the feature database and the models. ``max_image_size``: photos are
    scaled to this long side for feature extraction (px). ``matcher``: ``exhaustive``,
    ``vocabtree`` or ``auto`` (exhaustive up to :data:`EXHAUSTIVE_MAX` photos). ``vocab_tree``:
    a COLMAP 4 (faiss) vocabulary tree file for ``vocabtree``; by default the file of
    :data:`VOCAB_TREE_URL` in a model cache folder (see :func:`find_vocab_tree`).

    While it runs, SIGTERM kills the process at once (its default): pycolmap's calls run for
    minutes in C++, where a Python handler (warpsky.cli's, which raises Terminated) would wait for
    the call to return, or run in the mapping's progress callback and throw through C++.
    """
    pycolmap = import_pycolmap()

    image_dir, work_dir = Path(image_dir), Path(work_dir)
    names = list_photos(image_dir) if names is None else names
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / "database.db"
    if db.exists():
        db.unlink()
    pycolmap.set_random_seed(seed)
    pycolmap.logging.minloglevel = max(pycolmap.logging.minloglevel, 1)  # COLMAP's INFO lines drown the bars
    if matcher == "auto":
        matcher = "exhaustive" if len(names) <= EXHAUSTIVE_MAX else "vocabtree"
    if matcher not in ("exhaustive", "vocabtree"):
        raise ValueError(f"matcher must be auto, exhaustive or vocabtree, got {matcher!r}")
    if matcher == "vocabtree":
        vocab_tree = find_vocab_tree(vocab_tree)

    stages = tqdm(total=3, desc=f"SfM of {len(names)} photos", unit="stage")
    stages.set_postfix_str("features")
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = max_image_size
    extraction.num_threads = num_threads
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.PER_IMAGE,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    stages.update()
    stages.set_postfix_str(f"{matcher} matching")
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.VocabTreePairingOptions()
        pairing.vocab_tree_path = str(vocab_tree)
        pycolmap.match_vocabtree(db, pairing_options=pairing, device=pycolmap.Device.cpu)
    stages.update()
    stages.set_postfix_str("incremental mapping")
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads
    options.random_seed = seed
    bar = tqdm(total=len(names), desc="registering photos", unit="photo", leave=False)
    models = pycolmap.incremental_mapping(db, image_dir, work_dir / "models", options=options,
                                          next_image_callback=lambda: bar.update())
    stages.update()
    if not models:
        bar.close()
        stages.close()
        raise SfMError(f"incremental mapping of {len(names)} photos in {image_dir} found no model "
                       "(too few matches: photos of one place with overlap are needed)")
    best = max(models.values(), key=lambda r: r.num_reg_images())
    bar.update(best.num_reg_images() - bar.n)  # the callback skips the initial pair
    bar.close()
    stages.close()
    return best


def find_vocab_tree(path: str | os.PathLike | None = None) -> Path:
    """The vocabulary tree file: ``path``, else the default file name in the model cache folders
    (``$WARPSKY_MODEL_DIR``, ``~/.cache/warpsky/models``); the error says how to get one."""
    from ..segment.backends import model_cache_dirs

    if path is not None:
        if not Path(path).is_file():
            raise SfMError(f"vocabulary tree {path} does not exist")
        return Path(path)
    name = VOCAB_TREE_URL.rsplit("/", 1)[1]
    for d in model_cache_dirs():
        if (d / name).is_file():
            return d / name
    raise SfMError(
        f"matching more than {EXHAUSTIVE_MAX} photos uses a vocabulary tree: download {VOCAB_TREE_URL} into "
        f"{model_cache_dirs()[-1]} (or $WARPSKY_MODEL_DIR), pass --vocab-tree FILE, or use --matcher exhaustive"
    )
