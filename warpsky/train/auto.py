"""Fit a run's configuration to its scene (``warpsky train --auto``): what :mod:`warpsky.scene_profile` chose, within the
preset's budget, with the user's overrides on top.

The preset sets the most the run may spend (SH degree, cubemap side, Gaussian cap); the scene
may need less, and then gets less. The sky module is left out when the photos show no sky.
Appearance modelling is reported but kept: the neural sky is driven by the photos' sky
embeddings, and plain 3DGS (the one configuration without encoders) also drops the transient
masks, which cost 0.75 dB on a one-session close-up scene with people and cars
(docs/tradeoffs.md). A masks-only mode is what this choice still lacks.
"""

from __future__ import annotations

import dataclasses

from warpsky.scene_profile import Choice, choose, describe, profile_scene

from .config import RunConfig

#: override keys, as the CLI names them in its flags.
KEYS = ("sky_module", "appearance", "sh_degree", "cubemap_size", "cap_max")


def fit_to_scene(cfg: RunConfig, scene, overrides: dict[str, object] | None = None) -> tuple[RunConfig, str]:
    """(cfg fitted to ``scene``, a printable account of each choice and why)."""
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    if unknown := set(overrides) - set(KEYS):
        raise ValueError(f"unknown override(s) {sorted(unknown)}; choose from {KEYS}")
    suggested = choose(profile_scene(scene))
    budget = {"sh_degree": cfg.train.sh_degree, "cubemap_size": cfg.model.cubemap_size, "cap_max": cfg.train.cap_max}
    chosen: dict[str, Choice] = {}
    for name, c in suggested.items():
        if name in budget and c.value > budget[name]:
            c = Choice(budget[name], f"{c.reason}; the preset's budget is {budget[name]}")
        chosen[name] = c
    value = {name: overrides.get(name, c.value) for name, c in chosen.items()}
    train = dataclasses.replace(cfg.train, sh_degree=int(value["sh_degree"]), cap_max=int(value["cap_max"]))
    model = dataclasses.replace(cfg.model, cubemap_size=int(value["cubemap_size"]), sky_module=bool(value["sky_module"]))
    fitted = dataclasses.replace(cfg, train=train, model=model)
    notes = []
    if not value["appearance"]:
        notes.append("  -> appearance modelling stays on: the sky needs the photo encoders, and without them the "
                     "transient masks would go too")
    return fitted, "\n".join(["modelling only what the scene requires:", describe(chosen, overrides), *notes])
