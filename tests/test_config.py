"""warpsky.config: the presets by value, every transformation (ablation, baseline, choices, fitting
to a scene profile) by the fields it changes, and the JSON round trip of config.json."""

import dataclasses
import json
import math

import pytest

from warpsky import cli
from warpsky.config import (
    ABLATIONS, PRESETS, LossConfig, ModelConfig, RunConfig, TrainConfig, as_baseline, fit_to_profile, preset,
    with_ablation, with_choices,
)
from warpsky.run_folder import RunDir
from warpsky.scene_profile import SceneProfile

#: (iterations, max_side, sh_degree, cap_max, cubemap_size, encoder_input_size, encoder_channels,
#: appearance_crop)
EXPECTED = {
    "fast": (200, 64, 1, 3000, 16, 64, (8, 16, 16), 1.0),
    "balanced": (1000, 96, 2, 20_000, 32, 96, (16, 32, 32, 32), 1.0),
    "quality": (3000, 128, 3, 100_000, 64, 128, (16, 32, 64, 64), 1.0),
    "default": (30_000, 0, 3, 1_000_000, 256, 256, (16, 32, 64, 64), 0.5),
}


def _named(cfg: RunConfig) -> tuple:
    t, m = cfg.train, cfg.model
    return (t.iterations, t.max_side, t.sh_degree, t.cap_max, m.cubemap_size, m.encoder_input_size, m.encoder_channels,
            t.appearance_crop)


def _changes(before, after) -> dict:
    """{(section, field): new value} of the fields where two RunConfigs differ."""
    a, b = before.to_dict(), after.to_dict()
    return {(k, f): b[k][f] for k in a for f in a[k] if a[k][f] != b[k][f]}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_preset_sets_the_named_fields_and_round_trips(name):
    cfg = preset(name)
    assert _named(cfg) == EXPECTED[name]
    assert RunConfig.from_dict(cfg.to_dict()) == cfg  # a valid run config: config.json reads it back
    assert RunConfig.from_json(cfg.to_json()) == cfg


def test_default_preset_is_the_3dgs_schedule():
    """The numbers of 3DGS (Kerbl et al. 2023, graphdeco's arguments/__init__.py) and gsplat's
    densification defaults, written out: not compared with TrainConfig(), which the default
    preset is made from."""
    t = preset("default").train
    assert (t.iterations, t.sh_degree, t.sh_degree_interval, t.init_opacity) == (30_000, 3, 1000, 0.1)
    assert (t.lr_means, t.lr_means_final, t.lr_scales, t.lr_quats, t.lr_opacities) == (1.6e-4, 1.6e-6, 5e-3, 1e-3, 5e-2)
    assert (t.lr_sh0, t.lr_shN, t.lr_features) == (2.5e-3, pytest.approx(1.25e-4), 2.5e-3)
    assert (t.grow_grad2d, t.grow_scale3d, t.prune_opa, t.prune_scale3d) == (0.0002, 0.01, 0.005, 0.1)
    assert (t.refine_start, t.refine_stop, t.refine_every, t.reset_every, t.cap_max) == (500, 15_000, 100, 3000, 1_000_000)
    assert not t.baseline and not t.absgrad and t.max_side == 0 and t.downscale == 1.0
    assert (t.lr_model, t.lr_sky_texels, t.lr_model_decay) == (1e-3, 1e-2, 0.01)


def test_quality_schedule_fits_its_length():
    t = preset("quality").train
    assert (t.sh_degree_interval, t.refine_start, t.refine_stop, t.refine_every) == (500, 300, 2400, 150)
    assert t.sh_degree_interval * t.sh_degree < t.iterations  # every SH band is trained a while
    assert t.reset_every > t.iterations  # no opacity reset in a short schedule
    assert t.grow_grad2d == pytest.approx(0.001 * 96 / 128)


def test_networks_decay_to_a_hundredth_in_the_long_presets_only():
    """lr_model_decay: 0.01 for the runs of 3,000 steps or more, 0.1 for the 200-1,000-step ones."""
    assert {name: preset(name).train.lr_model_decay for name in ("fast", "balanced", "quality", "default")} == {
        "fast": 0.1, "balanced": 0.1, "quality": 0.01, "default": 0.01}


def test_presets_cost_more_in_order():
    sizes = [_named(preset(n))[:6] for n in ("fast", "balanced", "quality")]
    for cheaper, dearer in zip(sizes, sizes[1:]):
        assert all(a < b for a, b in zip(cheaper, dearer)), (cheaper, dearer)


def test_train_command_offers_every_preset_and_ablation():
    train = cli.build_parser()._subparsers._group_actions[0].choices["train"]
    choices = {a.dest: set(a.choices) for a in train._actions if a.dest in ("preset", "ablation")}
    assert choices["preset"] == set(PRESETS) == {"fast", "balanced", "quality", "default"}
    assert choices["ablation"] == set(ABLATIONS)
    with pytest.raises(ValueError, match="unknown preset 'cpu'"):
        preset("cpu")


def test_sh_degree_rises_one_band_per_interval():
    t = TrainConfig(sh_degree=2, sh_degree_interval=100)
    assert [t.sh_degree_at(s) for s in (0, 99, 100, 199, 200, 10_000)] == [0, 0, 1, 1, 2, 2]


def test_each_ablation_changes_exactly_its_switch():
    expected = {
        "full": {},
        "no_sky_module": {("model", "sky_module"): False},
        "no_implicit_cubemap": {("model", "implicit_cubemap"): False},
        "no_fine_sky_encoder": {("model", "fine_sky_encoder"): False},
        "no_sky_colour_match": {("model", "sky_colour_match"): False},
        "no_building_colour_match": {("model", "building_colour_match"): False},
        "no_feature": {("model", "gaussian_features"): False},
        "no_opaque_static": {("loss", "opaque_static"): False},
        "no_tv": {("loss", "tv"): False},
        "with_mutual_distillation": {("loss", "mutual_distillation"): True},
        "no_pseudo_masks": {("loss", "pseudo_masks"): False},
        "no_sky_level": {("loss", "lambda_sky_level"): 0.0},
        "no_appearance_crop": {("train", "appearance_crop"): 1.0},
    }
    assert set(ABLATIONS) == set(expected)
    base = preset("default")  # the preset with every part on, the appearance crop included
    for name, changes in expected.items():
        assert _changes(base, with_ablation(base, name)) == changes, name
    with pytest.raises(ValueError, match="ablation must be one of"):
        with_ablation(base, "no_such")


def test_baseline_writes_off_what_needs_masks_or_networks():
    base = preset("fast")
    assert _changes(base, as_baseline(base)) == {
        ("train", "baseline"): True, ("model", "sky_module"): False, ("loss", "pseudo_masks"): False,
        ("loss", "tv"): False, ("loss", "opaque_static"): False}
    md = with_ablation(base, "with_mutual_distillation")
    assert as_baseline(md).loss.mutual_distillation is False


def test_choices_set_their_fields():
    base = with_ablation(preset("fast"), "with_mutual_distillation")
    assert _changes(base, with_choices(base, {"sky_module": None, "sh_degree": None})) == {}
    assert _changes(base, with_choices(base, {"sky_module": False, "sh_degree": 0, "cubemap_size": 8, "cap_max": 99})) == {
        ("model", "sky_module"): False, ("train", "sh_degree"): 0, ("model", "cubemap_size"): 8,
        ("train", "cap_max"): 99}
    # masks only: no appearance model, and no mutual distillation (nothing to distil)
    assert _changes(base, with_choices(base, {"appearance": False})) == {
        ("model", "appearance_model"): False, ("loss", "mutual_distillation"): False}
    off = with_choices(base, {"appearance": False})
    assert _changes(off, with_choices(off, {"appearance": True})) == {("model", "appearance_model"): True}
    with pytest.raises(ValueError, match="unknown choice"):
        with_choices(base, {"sky": True})


def test_fitting_to_a_profile_stays_within_the_preset_and_obeys_overrides():
    # a scene without sky or appearance change, that would want more than the fast preset spends
    profile = SceneProfile(photos=40, sampled=24, sky_fraction=0.0, appearance_spread=0.0, pixel_angle=1 / 1000,
                           train_pixels=40 * 400 * 300, points=9000)
    base = preset("fast")
    cfg, account = fit_to_profile(base, profile)
    assert _changes(base, cfg) == {("model", "sky_module"): False, ("model", "appearance_model"): False}
    assert "sh_degree = 1  (40 training photos (degree 3 from 30, 2 from 15, 1 from 6); the preset's budget is 1)" in account
    assert "-> no sky module" in account and "-> masks only" in account
    cfg, account = fit_to_profile(base, profile, {"sky_module": True, "sh_degree": 0, "cap_max": None})
    assert _changes(base, cfg) == {("model", "appearance_model"): False, ("train", "sh_degree"): 0}
    assert "sky_module = True  (set by you; the scene suggests False" in account and "-> no sky module" not in account
    # a scene that needs less than the preset gets less
    small = dataclasses.replace(profile, photos=5, pixel_angle=0.2, train_pixels=100, sky_fraction=0.5,
                                appearance_spread=0.3)
    cfg, _ = fit_to_profile(preset("quality"), small)
    assert (cfg.train.sh_degree, cfg.model.cubemap_size, cfg.train.cap_max) == (0, 16, 10_000)
    assert cfg.model.sky_module and cfg.model.appearance_model
    with pytest.raises(ValueError, match="unknown override"):
        fit_to_profile(base, profile, {"sky": True})


def test_config_json_of_a_run_round_trips(tmp_path):
    cfg = as_baseline(dataclasses.replace(preset("balanced").replace(seed=3),
                                          loss=LossConfig(lambda_md=0.5)))
    run = RunDir(tmp_path / "run")
    run.create(tmp_path, cfg, "balanced", "cpu")
    meta, back = run.read_config()
    assert back == cfg and meta["preset"] == "balanced" and meta["scene"] == str(tmp_path.resolve())
    data = json.loads(run.config_path.read_text())
    assert data["model"]["encoder_channels"] == [16, 32, 32, 32] and data["train"]["seed"] == 3
    # absent sections and keys take their defaults (config.json files from before a key existed)
    assert RunConfig.from_dict({}) == RunConfig()
    assert RunConfig.from_dict({"model": {"cubemap_size": 8}}).model == ModelConfig(cubemap_size=8)


def test_a_run_that_predates_a_key_reads_back_as_it_ran(tmp_path):
    """A run's config.json without appearance_crop and lambda_sky_level was written before they
    existed: it read whole photos and had no sky level term, so it resumes that way. A config
    written by hand takes the defaults for the keys it leaves out."""
    from warpsky.config import ADDED_SINCE_RUNS
    from warpsky.run_folder import read_config_file

    cfg = preset("default")
    run = RunDir(tmp_path / "run")
    run.create(tmp_path, cfg, "default", "cpu")
    data = json.loads(run.config_path.read_text())
    del data["train"]["appearance_crop"], data["loss"]["lambda_sky_level"]
    run.config_path.write_text(json.dumps(data))
    _, old = read_config_file(run.root)
    assert old.train.appearance_crop == 1.0 and old.loss.lambda_sky_level == 0.0
    assert old == dataclasses.replace(cfg.replace(appearance_crop=1.0),
                                      loss=dataclasses.replace(cfg.loss, lambda_sky_level=0.0))
    assert cfg.train.appearance_crop == 0.5 and cfg.loss.lambda_sky_level == 0.1  # the defaults differ
    sections = {k: data[k] for k in ("train", "model", "loss")}  # the file also holds the run's meta keys
    assert RunConfig.from_dict(sections, written_by_run=True) == old
    by_hand = tmp_path / "mine.json"
    by_hand.write_text(json.dumps({"train": {"seed": 4}}))
    _, mine = read_config_file(by_hand)
    assert mine == RunConfig().replace(seed=4)
    # a key present in the file wins over the table
    sections["train"]["appearance_crop"] = 0.7
    assert RunConfig.from_dict(sections, written_by_run=True).train.appearance_crop == 0.7
    assert set(ADDED_SINCE_RUNS) <= {"train", "model", "loss"}


def test_every_key_added_since_runs_reads_back_other_than_its_default():
    """Each entry of ADDED_SINCE_RUNS names a real field and differs from its default (else it
    would not be needed); a run's file without the colour matches' keys loads with both off."""
    from warpsky.config import ADDED_SINCE_RUNS

    defaults = RunConfig().to_dict()
    for section, keys in ADDED_SINCE_RUNS.items():
        for key, value in keys.items():
            assert key in defaults[section] and defaults[section][key] != value, (section, key)
    sections = RunConfig().to_dict()
    del sections["model"]["sky_colour_match"], sections["model"]["building_colour_match"]
    old = RunConfig.from_dict(sections, written_by_run=True).model
    assert not old.sky_colour_match and not old.building_colour_match
    assert RunConfig.from_dict(sections).model == ModelConfig()


def test_bad_config_values_name_the_field():
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        RunConfig.from_json(json.dumps({"model": {"cubemap_sise": 4}}))
    with pytest.raises(ValueError, match="ModelConfig.cubemap_size must be"):
        RunConfig.from_json(json.dumps({"model": {"cubemap_size": "4"}}))
    with pytest.raises(ValueError, match="LossConfig.tv must be"):
        RunConfig.from_json(json.dumps({"loss": {"tv": 1}}))
    with pytest.raises(ValueError, match="keys 'train', 'model', 'loss'"):
        RunConfig.from_dict({"method": {}})
    with pytest.raises(ValueError, match="ssim_window"):
        LossConfig(ssim_window=4)
    with pytest.raises(ValueError, match="cubemap_size"):
        ModelConfig(cubemap_size=0)
    with pytest.raises(ValueError, match="TrainConfig.sh_degree"):
        TrainConfig(sh_degree=4)


@pytest.mark.parametrize("section, name, value", [
    (TrainConfig, "lr_means", math.nan), (TrainConfig, "lr_scales", math.inf), (TrainConfig, "grow_grad2d", math.nan),
    (TrainConfig, "downscale", math.nan), (LossConfig, "lambda_ssim", math.inf), (LossConfig, "opacity_eps", math.nan)])
def test_nan_or_infinite_rates_and_weights_name_the_field(section, name, value):
    """NaN passes every `< 0` check, and torch's optimisers name no option for it: the config refuses it."""
    with pytest.raises(ValueError, match=rf"{section.__name__}\.{name} must be a finite number, got {value}"):
        section(**{name: value})


def test_an_infinite_threshold_is_accepted():
    assert TrainConfig(prune_scale3d=math.inf).prune_scale3d == math.inf


def test_with_iterations_scales_the_schedule():
    """A preset run shortened to 7,000 steps keeps the 3DGS proportions: densification over the
    first half, opacity resets every tenth, SH bands every thirtieth (the default's 30,000-step
    schedule times 7/30); fields that must stay positive stay so; nothing else changes."""
    from warpsky.config import SCHEDULE_FIELDS, preset, with_iterations

    base = preset("default")
    short = with_iterations(base, 7000)
    assert {k: getattr(short.train, k) for k in ("iterations", *SCHEDULE_FIELDS)} == {
        "iterations": 7000, "refine_start": 117, "refine_stop": 3500, "refine_every": 23, "reset_every": 700,
        "sh_degree_interval": 233}
    assert short.replace(**{k: getattr(base.train, k) for k in ("iterations", *SCHEDULE_FIELDS)}) == base
    tiny = with_iterations(preset("fast"), 1)
    assert tiny.train.refine_every == tiny.train.sh_degree_interval == 1 and tiny.train.refine_start == 0


def test_cli_iterations_scale_a_presets_schedule_but_flags_win(synth_scene, tmp_path):
    from warpsky import cli

    out = tmp_path / "run"
    assert cli.main(["train", str(synth_scene), "-o", str(out), "--preset", "fast", "--iterations", "20",
                     "--max-side", "16", "--refine-every", "7", "--quiet"]) == 0
    train = json.loads((out / "config.json").read_text())["train"]
    assert (train["refine_start"], train["refine_stop"], train["refine_every"], train["sh_degree_interval"]) == (4, 16, 7, 10)
