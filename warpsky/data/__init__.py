"""Scene input: COLMAP models (:mod:`.colmap`), photos (:mod:`.images`), splits (:mod:`.split`)
and the :class:`~warpsky.data.scene.Scene` that ties them together."""
