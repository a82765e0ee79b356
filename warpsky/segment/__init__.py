"""Pseudo masks (sky / static / transient) from semantic segmenters; see :mod:`.classes` and
:mod:`.backends`."""
