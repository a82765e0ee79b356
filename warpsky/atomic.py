"""Atomic file replacement: write to a temporary name in the target's folder, then ``os.replace``.

A reader never sees a half-written file, and a failed write leaves the old file (if any) alone.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator


@contextlib.contextmanager
def atomic_target(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path beside ``path``; on normal exit it replaces ``path``.

    The temporary name (hidden, random) keeps the target's extension (some writers choose the format from it).
    If the body raises, the temporary file is removed and ``path`` is untouched.
    """
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(name)
    # a fresh name, not a created file, so the writer makes it with the usual (umask) permissions
    tmp = os.path.join(folder, f".{stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{ext}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
