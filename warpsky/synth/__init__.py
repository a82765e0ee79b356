"""A generated in-the-wild scene with known truth (see :mod:`.generate`), rendered by an
independent torch ray caster (:mod:`.raycast`), not warpsky's rasteriser."""
