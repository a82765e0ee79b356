"""Fit a run's configuration to its scene (``warpsky train``, unless ``--no-auto``; the library's
:func:`warpsky.train.driver.train` takes the configuration as given): what
:mod:`warpsky.scene_profile` chose, within the preset's budget, with the user's overrides on top.

The preset sets the most the run may spend (SH degree, cubemap side, Gaussian cap); the scene
may need less, and then gets less. The sky module is left out when the photos show no sky (the
Gaussians are then composed over a learned background colour, not black). Appearance modelling
is left out when the photos share one appearance: "masks only" (``ModelConfig.appearance_model``
off: no encoders, no appearance MLP, no feature F, no mutual distillation), where the transient
masks still keep people and cars out of the loss (docs/tradeoffs.md).
"""

from __future__ import annotations

import dataclasses

from warpsky.scene_profile import Choice, choose, describe, profile_scene

from .config import RunConfig

#: override keys, as the CLI names them in its flags.
KEYS = ("sky_module", "appearance", "sh_degree", "cubemap_size", "cap_max")


def apply_choices(cfg: RunConfig, values: dict[str, object]) -> RunConfig:
    """``cfg`` with the choices ``values`` (keys of :data:`KEYS`; absent or None: unchanged).
    ``appearance`` False is masks only: ModelConfig.appearance_model and
    LossConfig.mutual_distillation off; True turns appearance_model on."""
    values = {k: v for k, v in values.items() if v is not None}
    if unknown := set(values) - set(KEYS):
        raise ValueError(f"unknown choice(s) {sorted(unknown)}; choose from {KEYS}")
    train = {k: int(values[k]) for k in ("sh_degree", "cap_max") if k in values}
    model = {"cubemap_size": int(values["cubemap_size"])} if "cubemap_size" in values else {}
    if "sky_module" in values:
        model["sky_module"] = bool(values["sky_module"])
    loss = {}
    if "appearance" in values:
        model["appearance_model"] = bool(values["appearance"])
        if not values["appearance"]:
            loss["mutual_distillation"] = False
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **train),
                               model=dataclasses.replace(cfg.model, **model), loss=dataclasses.replace(cfg.loss, **loss))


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
    notes = []
    if not value["sky_module"]:
        notes.append("  -> no sky module: the Gaussians are composed over a learned background colour")
    if not value["appearance"]:
        notes.append("  -> masks only: no photo encoders, appearance MLP or mutual distillation; the transient "
                     "masks still exclude pixels from the loss")
    account = "\n".join(["modelling only what the scene requires (--no-auto: the preset as is):",
                         describe(chosen, overrides), *notes])
    return apply_choices(cfg, value), account
