"""Train/test splits: NeRF-W ``.tsv`` files (Photo Tourism), explicit lists, every k-th photo.

The NeRF-W format is tab-separated with a header ``filename  id  split  dataset``; ``split`` is
``train`` or ``test``; ``id`` may be empty (Photo Tourism's files leave it blank for some rows).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Iterable, Sequence

from ..atomic import write_text

SPLITS = ("train", "test")


class SplitError(ValueError):
    """A split file or list is malformed or names photos that are not in the scene."""


def read_nerfw_tsv(path: str | os.PathLike) -> dict[str, str]:
    """Read a NeRF-W split file into {filename: "train" | "test"}."""
    path = Path(path)
    if not path.is_file():
        raise SplitError(f"split file {path} does not exist")
    rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8")), delimiter="\t"))
    if not rows or [c.strip() for c in rows[0][:3]] != ["filename", "id", "split"]:
        raise SplitError(f"{path}: the header must start with 'filename<TAB>id<TAB>split', got {rows[:1]}")
    out: dict[str, str] = {}
    for line_no, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) < 3:
            raise SplitError(f"{path}:{line_no}: expected at least 3 tab-separated columns, got {row}")
        name, split = row[0].strip(), row[2].strip()
        if split not in SPLITS:
            raise SplitError(f"{path}:{line_no}: split must be 'train' or 'test', got {split!r}")
        if name in out:
            raise SplitError(f"{path}:{line_no}: {name} is listed twice")
        out[name] = split
    return out


def write_nerfw_tsv(path: str | os.PathLike, split: dict[str, str], dataset: str = "warpsky") -> None:
    """Write {filename: split} as a NeRF-W tsv (ids numbered from 0 in the given order)."""
    lines = ["filename\tid\tsplit\tdataset"]
    for i, (name, s) in enumerate(split.items()):
        if s not in SPLITS:
            raise SplitError(f"split of {name} must be 'train' or 'test', got {s!r}")
        lines.append(f"{name}\t{i}\t{s}\t{dataset}")
    write_text(path, "\n".join(lines) + "\n")


def split_every_k(names: Sequence[str], k: int) -> dict[str, str]:
    """Every k-th photo (sorted by name, starting with the first) goes to test, the rest to train."""
    if k < 2:
        raise SplitError(f"every-k split needs k >= 2, got {k}")
    return {n: ("test" if i % k == 0 else "train") for i, n in enumerate(sorted(names))}


def read_test_list(path: str | os.PathLike) -> list[str]:
    """The test photo names of a text file, one a line (blank lines and surrounding spaces
    ignored); SplitError naming the file when it is missing, empty or names a photo twice."""
    path = Path(path)
    if not path.is_file():
        raise SplitError(f"test list {path} does not exist")
    names: list[str] = []
    for line_no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        name = line.strip()
        if name in names:
            raise SplitError(f"{path}:{line_no}: {name} is listed twice")
        if name:
            names.append(name)
    if not names:
        raise SplitError(f"test list {path} names no photo")
    return names


def split_from_list(names: Sequence[str], test_names: Iterable[str], where: str = "the scene") -> dict[str, str]:
    """The photos named in ``test_names`` go to test, the others to train; SplitError when the
    list names photos that are not among ``names`` (the photos of ``where``, for the message)."""
    test = set(test_names)
    unknown = sorted(test - set(names))
    if unknown:
        raise SplitError(f"the test list names {len(unknown)} photos that are not in {where}: {unknown[:5]}")
    return {n: ("test" if n in test else "train") for n in sorted(names)}


def check_split(split: dict[str, str], names: Sequence[str], source: str) -> dict[str, str]:
    """Restrict ``split`` to ``names``; raise when a photo of the scene has no entry.

    Photo Tourism's tsv files list photos that COLMAP did not register, so extra entries are
    fine; a registered photo without an entry is an error naming ``source``.
    """
    missing = [n for n in names if n not in split]
    if missing:
        raise SplitError(f"{source} has no entry for {len(missing)} photos of the scene, e.g. {missing[:5]}")
    return {n: split[n] for n in names}
