"""Sub-commands of the ``warpsky`` CLI (see warpsky.cli)."""
