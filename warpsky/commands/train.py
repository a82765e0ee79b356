"""``warpsky train SCENE_DIR -o RUN_DIR``: train the sky-aware model (or the plain 3DGS baseline).

The configuration starts from a preset (``--preset``; without it the device's: ``default`` on
a GPU, ``balanced`` on the CPU) or from a config.json (``--config``, e.g. another run's, which it
then repeats); every TrainConfig field has a flag made from the dataclass (``--lr-means``,
``--refine-every``, ...) that overrides it; then the ablation, the baseline and the fitting to
the scene (``--auto``) apply. The first line printed says which device and preset were chosen
and why.
"""

from __future__ import annotations

import argparse
import dataclasses
import re

from .device import add_device_option

#: TrainConfig fields whose flag is written by hand, for a meaning beyond setting the field:
#: --iterations (with --resume: the new total), --baseline (warpsky.config.as_baseline), and
#: --sh-degree / --cap-max (modelling choices that --auto would otherwise make).
OWN_FLAGS = ("iterations", "baseline", "sh_degree", "cap_max")
#: the flags of the modelling choices (keys of warpsky.config.CHOICES).
CHOICE_FLAGS = {"sky_module": "--sky", "appearance": "--appearance-model", "sh_degree": "--sh-degree",
                "cubemap_size": "--cubemap-size", "cap_max": "--cap-max"}
#: the generated flags' values live in the parsed arguments under this prefix + the field name.
FIELD_DEST = "train_config."


def flag_name(field: str) -> str:
    """``--lr-means`` for ``lr_means``."""
    return "--" + field.replace("_", "-")


def add_config_flags(group) -> None:
    """One flag per TrainConfig field not in :data:`OWN_FLAGS`, typed as the field, with the
    first sentence of its docstring as help; booleans get ``--name / --no-name``. Not given:
    None (the preset's or the --config file's value stays)."""
    import typing

    from warpsky.config import TrainConfig, field_docs

    docs, hints = field_docs(TrainConfig), typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        if f.name in OWN_FLAGS:
            continue
        kind = hints[f.name]
        doc = re.split(r"(?<=\.)\s", " ".join(docs.get(f.name, "").split()), maxsplit=1)[0]
        if kind is bool:
            group.add_argument(flag_name(f.name), dest=FIELD_DEST + f.name, action=argparse.BooleanOptionalAction,
                               help=doc)
        else:
            group.add_argument(flag_name(f.name), dest=FIELD_DEST + f.name, type=kind, metavar=kind.__name__.upper(),
                               help=doc)


def register(subparsers) -> None:
    from warpsky.config import ABLATIONS, PRESETS

    p = subparsers.add_parser(
        "train",
        help="train Gaussians + sky on a scene folder; writes a run folder (config, metrics, checkpoints, previews)",
        description="Train on SCENE_DIR (from `warpsky prepare` or `warpsky synth`) into RUN_DIR. Ctrl-C (or SIGTERM) "
        "writes a checkpoint and stops; --resume continues from it. See docs/training.md.",
    )
    p.add_argument("scene", nargs="?", help="scene folder (optional with --resume: the run's own; with --config: "
                   "the file's scene when not given)")
    p.add_argument("-o", "--out", required=True, help="run folder")
    p.add_argument("--preset", choices=list(PRESETS),
                   help="fast: CPU smoke test (64 px, 200 it); balanced: recorded CPU runs (96 px, 1000 it); quality: "
                   "GPU-sized short schedule (128 px, SH 3, 3000 it); "
                   "default: the 3DGS schedule (30k it, full networks). Without it: default on a GPU, balanced on "
                   "the CPU")
    p.add_argument("--config", metavar="CONFIG_JSON",
                   help="start from this config.json instead of a preset (a run's, or a run folder: repeats that run, "
                   "its scene unless SCENE_DIR is given; flags still override it; --auto is then off unless given)")
    p.add_argument("--iterations", type=int, help="number of steps (overrides the preset, whose densification, "
                   "opacity-reset and SH schedule is scaled alike, as gsplat does; flags still set any of it; with "
                   "--config the file's schedule stays; with --resume: the new total, the schedule kept)")
    add_device_option(p)
    p.add_argument("--baseline", action="store_true", help="plain 3DGS: no appearance, no sky, no masks")
    p.add_argument("--ablation", choices=sorted(ABLATIONS), help="switch one part of the method off (default full)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its last checkpoint "
                   "(its config.json; only --iterations, --device, --tensorboard and --quiet apply)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also log losses, PSNR, Gaussian count and previews to RUN_DIR/tensorboard (needs "
                   "pip install 'warpsky[tensorboard]')")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    auto = p.add_argument_group("fitting the model to the scene (new runs; see docs/tradeoffs.md)")
    auto.add_argument("--auto", action=argparse.BooleanOptionalAction,
                      help="look at the scene first and model only what it requires, within the preset: sky module, "
                           "appearance modelling (off: masks only), SH degree, cubemap side, Gaussian cap; the choices "
                           "are printed (default on, off with --config; --no-auto: the preset as is; "
                           "docs/tradeoffs.md). --baseline and --ablation turn it off")
    auto.add_argument("--sky", choices=["on", "off"],
                      help="set the sky module (off: a learned background colour); this and the next flags also "
                           "apply with --no-auto")
    auto.add_argument("--appearance-model", choices=["on", "off"],
                      help="set appearance modelling (off: masks only, no encoders; transient masks still apply)")
    auto.add_argument("--sh-degree", type=int, help="set the SH degree")
    auto.add_argument("--cubemap-size", type=int, help="set the cubemap side (texels)")
    auto.add_argument("--cap-max", type=int, help="set the cap on the number of Gaussians")
    add_config_flags(p.add_argument_group(
        "training settings (one flag per TrainConfig field, docs/training.md; not given: the preset's or --config's "
        "value)"))
    p.set_defaults(run=run)


def given_settings(args) -> dict[str, object]:
    """The TrainConfig fields set by generated flags: {field: value}."""
    return {k[len(FIELD_DEST):]: v for k, v in vars(args).items() if k.startswith(FIELD_DEST) and v is not None}


def starting_config(args, device: str):
    """(RunConfig to start from, preset name recorded in config.json, why, scene folder) from
    --config or --preset (without either: the device's preset)."""
    from warpsky import config

    if args.config:
        from warpsky.run_folder import read_config_file

        if args.preset:
            raise ValueError("--preset and --config do not combine: the file holds the whole configuration")
        meta, cfg = read_config_file(args.config)
        scene = args.scene or meta["scene"]
        if scene is None:
            raise ValueError(f"--config {args.config} names no scene: give SCENE_DIR")
        return cfg, meta["preset"] or "custom", f"the configuration of {args.config}", scene
    if args.scene is None:
        raise ValueError("a scene folder is needed (unless --resume or --config)")
    if args.preset:
        return config.preset(args.preset), args.preset, "--preset", args.scene
    name = "default" if device.startswith("cuda") else "balanced"
    t = config.preset(name).train
    size = f"{t.max_side} px photos" if t.max_side else "full-size photos"
    why = (f"no --preset; on a GPU: {size}, {t.iterations:,} steps" if name == "default" else
           f"no --preset; on the CPU: {size}, {t.iterations:,} steps; the 30,000-step default preset is for a GPU")
    return config.preset(name), name, why, args.scene


def run(args) -> int:
    from warpsky import config
    from warpsky.train.driver import train

    settings = given_settings(args)
    onoff = {"on": True, "off": False, None: None}
    choices = {"sky_module": onoff[args.sky], "appearance": onoff[args.appearance_model],
               "sh_degree": args.sh_degree, "cubemap_size": args.cubemap_size, "cap_max": args.cap_max}
    device_line = f"device {args.device} ({args.device_reason})"
    cfg = preset = None
    if args.resume:
        ignored = [flag_name(k) for k in settings] + [
            f for f, v in (("--preset", args.preset), ("--config", args.config), ("--baseline", args.baseline or None),
                           ("--ablation", args.ablation), ("--auto/--no-auto", args.auto)) if v is not None]
        ignored += [CHOICE_FLAGS[k] for k, v in choices.items() if v is not None]
        if ignored:
            raise ValueError(f"--resume continues {args.out} as its config.json says; {', '.join(ignored)} would not "
                             "apply (only --iterations, --device, --tensorboard and --quiet do)")
        print(f"{device_line}; resuming {args.out} with its config.json")
    else:
        from warpsky.run_folder import RunDir

        RunDir(args.out).refuse_existing()  # before the scene is read and fitted, not after
        cfg, preset, why, scene = starting_config(args, args.device)
        print(f"{device_line}; preset {preset} ({why})")
        args.scene = scene
        if args.baseline and any(v is not None for v in choices.values()):
            raise ValueError(f"{', '.join(CHOICE_FLAGS.values())} do not combine with --baseline (plain 3DGS as the "
                             "preset sets it)")
        ablation = args.ablation or "full"
        cfg = config.with_ablation(cfg, ablation)
        if args.iterations is not None and not args.config:  # a preset's schedule follows the run's length
            cfg = config.with_iterations(cfg, args.iterations)
        cfg = cfg.replace(**settings)
        auto = args.auto if args.auto is not None else not args.config
        if args.baseline:
            cfg = config.as_baseline(cfg)
        elif auto and ablation == "full":
            from warpsky.run_folder import open_scene
            from warpsky.scene_profile import profile_scene

            cfg, account = config.fit_to_profile(cfg, profile_scene(open_scene(args.scene, cfg)), choices)
            print(account)
        else:
            cfg = config.with_choices(cfg, choices)
    trainer, interrupted = train(args.scene, args.out, cfg, preset=preset, device=args.device,
                                 resume=args.resume, iterations=args.iterations, progress=not args.quiet,
                                 tensorboard=args.tensorboard)
    state = "interrupted" if interrupted else "finished"
    print(f"{state} at step {trainer.step} ({trainer.train_seconds:.0f} s, {trainer.model.num_gaussians} Gaussians); "
          f"checkpoint {args.out}/checkpoints/last.pt" + ("; continue with --resume" if interrupted else ""))
    return 130 if interrupted else 0
