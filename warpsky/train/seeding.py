"""Seeds derived from several integers.

torch's CPU generator keeps only the low 32 bits of a seed (``manual_seed(7 << 32)`` and
``manual_seed(8 << 32)`` give the same numbers), so seeds are not combined by shifting: the parts
are hashed into 32 bits instead, the same on every platform and process.
"""

from __future__ import annotations

import hashlib


def derived_seed(*parts: int) -> int:
    """A 32-bit seed from the integers ``parts`` (e.g. the run's seed and a step number); any
    change of any part gives an unrelated seed."""
    text = ",".join(str(int(p)) for p in parts).encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=4).digest(), "little")
