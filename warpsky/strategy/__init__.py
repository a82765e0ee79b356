"""Adaptive density control: pure ops on parameters + optimizers, and the 3DGS strategy."""

from .default import DefaultStrategy
from .ops import duplicate, remove, reset_opacity, split

__all__ = ["DefaultStrategy", "duplicate", "remove", "reset_opacity", "split"]
