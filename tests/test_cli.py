"""The command line as a person meets it: help without torch, the version, defaults that follow
the machine, one-line errors that leave nothing behind, and bad photos named before any work."""

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import torch
from PIL import Image

import warpsky
from command_line import fails, stderr_lines
from warpsky import cli
from warpsky.commands import device as device_option
from warpsky.commands import train as train_command
from warpsky.config import TrainConfig, preset
from warpsky.data.scene import SceneError
from warpsky.run_folder import RunDir


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args", [["--help"], ["train", "--help"], ["--version"]])
def test_help_and_version_import_neither_torch_nor_warp(args):
    code = ("import sys\nfrom warpsky.cli import main\ncode = main(%r)\n"
            "print('EXIT', code, sorted(m for m in ('torch', 'warp', 'numpy') if m in sys.modules))" % args)
    out = run_python(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "EXIT 0 []"


def test_python_dash_m_warpsky_prints_the_installed_version():
    out = subprocess.run([sys.executable, "-m", "warpsky", "--version"], capture_output=True, text=True, timeout=120)
    assert (out.returncode, out.stdout) == (0, f"warpsky {version('warpsky')}\n")
    assert version("warpsky") == warpsky.__version__


def test_rasterize_is_imported_on_first_use():
    out = run_python("import sys, warpsky\nprint('torch' in sys.modules)\nf = warpsky.rasterize\n"
                     "print('torch' in sys.modules, f.__module__)")
    assert out.stdout.split() == ["False", "True", "warpsky.render"]
    with pytest.raises(AttributeError, match="no attribute 'rasterise'"):
        warpsky.rasterise  # noqa: B018


# ---------------------------------------------------------------------------- defaults

def test_device_follows_what_torch_sees(monkeypatch):
    chosen = device_option.choose_device(None)
    assert chosen[0] == "cuda" if torch.cuda.is_available() else chosen == ("cpu", "torch sees no CUDA GPU")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda i=0: "Test GPU")
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert device_option.choose_device(None) == ("cuda", "torch sees Test GPU; --device cpu to use the CPU")
    assert device_option.choose_device("cuda:1") == ("cuda:1", "--device")
    with pytest.raises(ValueError, match=r"--device cuda:2: torch sees 2 CUDA GPU\(s\), cuda:0 to cuda:1"):
        device_option.choose_device("cuda:2")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert device_option.choose_device(None) == ("cpu", "torch sees no CUDA GPU")
    with pytest.raises(ValueError, match="--device cuda: torch sees no CUDA GPU on this machine; use --device cpu"):
        device_option.choose_device("cuda")
    with pytest.raises(ValueError, match="--device gpu: not a device name"):
        device_option.choose_device("gpu")
    with pytest.raises(ValueError, match="--device mps: warpsky runs on cpu or cuda"):
        device_option.choose_device("mps")


def train_args(*argv: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(["train", *argv])


def test_preset_follows_the_device():
    gpu, name, why, _ = train_command.starting_config(train_args("scene", "-o", "run"), "cuda")
    assert (gpu, name) == (preset("default"), "default")
    assert why == "no --preset; on a GPU: full-size photos, 30,000 steps"
    cpu, name, why, _ = train_command.starting_config(train_args("scene", "-o", "run"), "cpu")
    assert (cpu, name) == (preset("balanced"), "balanced")
    assert why == ("no --preset; on the CPU: 96 px photos, 1,000 steps; the 30,000-step default preset is for a GPU")
    chosen, name, why, _ = train_command.starting_config(train_args("scene", "-o", "run", "--preset", "fast"), "cuda")
    assert (chosen, name, why) == (preset("fast"), "fast", "--preset")


def test_first_line_of_train_says_device_and_preset(synth_scene, tmp_path, capsys):
    assert cli.main(["train", str(synth_scene), "-o", str(tmp_path / "run"), "--iterations", "1", "--max-side", "24",
                     "--device", "cpu", "--quiet", "--no-auto"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first == ("device cpu (--device); preset balanced (no --preset; on the CPU: 96 px photos, 1,000 steps; "
                     "the 30,000-step default preset is for a GPU)")
    assert json.loads((tmp_path / "run" / "config.json").read_text())["preset"] == "balanced"


# ---------------------------------------------------------------------------- one-line errors

def test_train_without_a_scene_folder(tmp_path):
    fails(["train", str(tmp_path / "nowhere"), "-o", str(tmp_path / "run"), "--preset", "fast"],
          f"scene folder {tmp_path / 'nowhere'} does not exist")
    assert not (tmp_path / "run").exists()


def test_train_refusal_leaves_an_existing_folder_as_it_was(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "notes.txt").write_text("mine")
    fails(["train", str(tmp_path / "nowhere"), "-o", str(tmp_path / "run"), "--preset", "fast"], "does not exist")
    assert [p.name for p in (tmp_path / "run").iterdir()] == ["notes.txt"]


def test_train_into_a_run_is_refused_before_the_scene_is_read(render_run, synth_scene, capsys):
    """The refusal comes before the scene is opened and fitted (no fitting account printed)."""
    before = (render_run / "config.json").read_bytes()
    fails(["train", str(synth_scene), "-o", str(render_run), "--preset", "fast", "--auto"],
          f"{render_run} already holds a run", "pass --resume")
    assert "cap_max" not in capsys.readouterr().out
    assert (render_run / "config.json").read_bytes() == before


@pytest.mark.parametrize("command", [["eval"], ["render", "-o", "OUT", "--cubemap", "sky.exr"], ["train", "--resume"]])
def test_a_run_whose_scene_was_moved(render_run, tmp_path, command):
    """The error names the scene folder and the config.json that names it, and says what to do."""
    run = tmp_path / "run"
    shutil.copytree(render_run, run)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "scene": str(tmp_path / "gone")}))
    args = ["train", "-o", str(run), "--resume"] if command[0] == "train" else \
        [command[0], str(run)] + [a.replace("OUT", str(tmp_path / "out")) for a in command[1:]]
    fails(args, f"scene folder {tmp_path / 'gone'}, which {run / 'config.json'} names, does not exist",
          "set \"scene\" in that file")


@pytest.mark.parametrize("command", [["eval"], ["render", "-o", "OUT", "--appearance", "x.png"], ["view"],
                                     ["export-ply", "-o", "OUT/scene.ply"],
                                     ["export-sky", "--appearance", "x.png", "-o", "OUT/sky.exr"]])
def test_a_missing_run(command, tmp_path):
    args = [command[0], str(tmp_path / "no-run")] + [a.replace("OUT", str(tmp_path / "out")) for a in command[1:]]
    if command[0] == "view":
        pytest.importorskip("viser")
    fails(args, f"{tmp_path / 'no-run'} is not a warpsky run folder: {tmp_path / 'no-run' / 'config.json'} is missing")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_prepare_checks_its_input_folder_first(tmp_path, monkeypatch):
    monkeypatch.setenv("WARPSKY_MODEL_DIR", str(tmp_path / "no-models"))  # the default backend has no model here
    fails(["prepare", str(tmp_path / "photos"), "-o", str(tmp_path / "scene")],
          f"input folder {tmp_path / 'photos'} does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "notes.txt").write_text("no photo")
    fails(["prepare", str(tmp_path / "photos"), "-o", str(tmp_path / "scene")], f"{tmp_path / 'photos'} holds no photos")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos"]



def test_prepare_checks_its_test_list_before_the_model(synth_scene, tmp_path, monkeypatch):
    monkeypatch.setenv("WARPSKY_MODEL_DIR", str(tmp_path / "no-models"))  # the default backend has no model here
    fails(["prepare", str(synth_scene), "-o", str(tmp_path / "scene"), "--test-list", str(tmp_path / "test.txt")],
          f"test list {tmp_path / 'test.txt'} does not exist")
    (tmp_path / "test.txt").write_text("photo_001.png\nphoto_1.png\n")
    fails(["prepare", str(synth_scene), "-o", str(tmp_path / "scene"), "--test-list", str(tmp_path / "test.txt"),
           "--backend", "masks", "--model", str(synth_scene / "masks")],
          f"the test list names 1 photos that are not in {synth_scene / 'images'}: ['photo_1.png']")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["test.txt"]

def test_usage_errors_are_one_line_with_status_2(tmp_path):
    fails(["train", "scene"], "the following arguments are required: -o/--out (see warpsky train --help)", status=2)
    fails(["train", "scene", "-o", str(tmp_path / "r"), "--refine-every", "often"], "--refine-every: invalid int value",
          status=2)
    fails(["export-sky", "run", "--appearance", "a.png", "-o", "s.exr", "--size", "0"],
          "unrecognized arguments: --size 0 (see warpsky export-sky --help)", status=2)


def test_debug_lets_the_error_through_with_its_traceback(tmp_path):
    with pytest.raises(SceneError, match="does not exist"):
        cli.main(["train", str(tmp_path / "nowhere"), "-o", str(tmp_path / "run"), "--debug"])
    with pytest.raises(SceneError, match="does not exist"):
        cli.main(["--debug", "train", str(tmp_path / "nowhere"), "-o", str(tmp_path / "run")])


def test_one_line_keeps_the_kind_of_an_unexpected_error():
    assert cli.one_line(SceneError("scene x\nhas no images/")) == "scene x has no images/"
    assert cli.one_line(FileNotFoundError(2, "No such file or directory", "a/b.png")) == "a/b.png: No such file or directory"
    assert cli.one_line(SystemExit("bad --flag")) == "bad --flag"
    assert cli.one_line(RuntimeError("boom")) == "RuntimeError: boom (unexpected; --debug shows the traceback)"


def test_an_unexpected_error_is_one_line_too(synth_scene, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("the kernel fell over")

    monkeypatch.setattr("warpsky.train.driver.Trainer", broken)
    fails(["train", str(synth_scene), "-o", str(tmp_path / "run"), "--preset", "fast", "--no-auto"],
          "RuntimeError: the kernel fell over (unexpected; --debug shows the traceback)")
    assert not (tmp_path / "run").exists()


def test_run_folder_creation_removes_what_a_failed_start_wrote(tmp_path):
    cfg = preset("fast")
    fresh = RunDir(tmp_path / "fresh")
    with pytest.raises(ValueError, match="no trainer"), fresh.creating(tmp_path, cfg, "fast", "cpu"):
        (fresh.root / "undistorted").mkdir(parents=True)
        raise ValueError("no trainer")
    assert not fresh.root.exists()
    kept = RunDir(tmp_path / "kept")
    kept.root.mkdir()
    (kept.root / "mine.txt").write_text("x")
    with pytest.raises(ValueError), kept.creating(tmp_path, cfg, "fast", "cpu"):
        (kept.root / "undistorted").mkdir()
        (kept.root / "undistorted" / "a.png").write_text("x")
        raise ValueError("no trainer")
    assert [p.name for p in kept.root.iterdir()] == ["mine.txt"]
    with kept.creating(tmp_path, cfg, "fast", "cpu"):
        assert not kept.config_path.exists()  # config.json only once the block has succeeded
    assert kept.read_config()[1] == cfg


# ---------------------------------------------------------------------------- photos that cannot be read

def cut_jpeg(photo: Path, into: Path) -> None:
    """Write ``photo`` as a JPEG cut off halfway into ``into`` (whatever its suffix)."""
    Image.open(photo).convert("RGB").save(into.with_suffix(".tmp"), "JPEG")
    data = into.with_suffix(".tmp").read_bytes()
    into.with_suffix(".tmp").unlink()
    into.write_bytes(data[: len(data) // 2])


def scene_with_bad_photos(synth_scene, tmp_path) -> Path:
    """A copy of the generated scene whose photo_003 is a truncated JPEG and photo_006 a
    truncated PNG (names kept: the COLMAP model still lists them)."""
    scene = tmp_path / "scene"
    shutil.copytree(synth_scene, scene)
    cut_jpeg(scene / "images" / "photo_003.png", scene / "images" / "photo_003.png")
    png = scene / "images" / "photo_006.png"
    png.write_bytes(png.read_bytes()[:-40])
    return scene


def test_train_names_every_unreadable_photo_before_any_work(synth_scene, tmp_path):
    scene = scene_with_bad_photos(synth_scene, tmp_path)
    message = fails(["train", str(scene), "-o", str(tmp_path / "run"), "--preset", "fast"],
                    f"2 file(s) of scene {scene} cannot be read",
                    f"cannot read photo {scene / 'images' / 'photo_003.png'}: the JPEG data stops before its end marker",
                    f"cannot read photo {scene / 'images' / 'photo_006.png'}: ",
                    f"`warpsky prepare {scene} -o NEW_SCENE --backend masks --model {scene / 'masks'}`")
    assert "photo_000" not in message
    assert not (tmp_path / "run").exists()


def test_prepare_leaves_unreadable_photos_out_saying_so(synth_scene, tmp_path, capsys):
    source = scene_with_bad_photos(synth_scene, tmp_path)
    out = tmp_path / "prepared"
    assert cli.main(["prepare", str(source), "-o", str(out), "--backend", "masks", "--model", str(source / "masks")]) == 0
    lines = stderr_lines(capsys.readouterr().err)
    warning = [line for line in lines if line.startswith("warning:")]
    assert len(warning) == 1 and warning[0].startswith("warning: left 2 photo(s) that cannot be read out of the scene: ")
    assert "photo_003.png" in warning[0] and "photo_006.png" in warning[0]
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == sorted(p.name for p in (synth_scene / "images").iterdir() if p.stem not in ("photo_003", "photo_006"))
    summary = json.loads((out / "prepare.json").read_text())
    assert sorted(summary["left_out"]) == ["photo_003.png", "photo_006.png"] and summary["registered"] == len(names)
    from warpsky.data.scene import Scene

    assert sorted(v.name for v in Scene.load(out).views) == names  # the new scene opens: its model lacks them too


@pytest.mark.parametrize("flag", [None, "--track-check"])
def test_prepare_track_check_flag(synth_scene, tmp_path, capsys, flag):
    """Off by default, on when asked, and then reported."""
    out = tmp_path / "prepared"
    argv = ["prepare", str(synth_scene), "-o", str(out), "--backend", "masks", "--model", str(synth_scene / "masks")]
    assert cli.main(argv + ([flag] if flag else [])) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("track check:")]
    summary = json.loads((out / "prepare.json").read_text())
    if flag == "--track-check":
        assert lines == ["track check: 0 transient region(s) holding SfM points made static (0.0% of the pixels); "
                         "0 photo(s) with too few static points to check"]
        assert summary["track_check"]["regions"] == 0
    else:
        assert lines == [] and "track_check" not in summary


# ---------------------------------------------------------------------------- TrainConfig flags and --config

def test_every_train_config_field_has_a_typed_flag():
    generated = [f for f in dataclasses.fields(TrainConfig) if f.name not in train_command.OWN_FLAGS]
    argv, expected = [], {}
    for f in generated:
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            argv.append("--no-" + flag[2:] if f.default else flag)
            expected[f.name] = not f.default
        elif f.type in ("int", int):
            argv += [flag, "7"]
            expected[f.name] = 7
        else:
            argv += [flag, "0.25"]
            expected[f.name] = 0.25
    assert train_command.given_settings(train_args("scene", "-o", "run", *argv)) == expected
    assert train_command.given_settings(train_args("scene", "-o", "run")) == {}
    own = cli.build_parser().parse_args(["train", "s", "-o", "r", "--iterations", "5", "--sh-degree", "1",
                                         "--cap-max", "9", "--baseline"])
    assert (own.iterations, own.sh_degree, own.cap_max, own.baseline) == (5, 1, 9, True)
    # the help of a generated flag is its field's docstring
    help_text = cli.build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    assert "Steps between refines." in " ".join(help_text.split())


def test_config_repeats_a_run_and_flags_override_it(synth_scene, tmp_path, capsys):
    first = tmp_path / "first"
    assert cli.main(["train", str(synth_scene), "-o", str(first), "--preset", "fast", "--iterations", "6",
                     "--max-side", "32", "--lr-means", "0.002", "--refine-every", "3", "--refine-start", "2",
                     "--grow-grad2d", "0.0005", "--quiet"]) == 0
    written = json.loads((first / "config.json").read_text())
    assert written["train"]["lr_means"] == 0.002 and written["train"]["refine_every"] == 3
    assert written["train"]["max_side"] == 32 and written["train"]["iterations"] == 6
    capsys.readouterr()

    again = tmp_path / "again"
    assert cli.main(["train", "--config", str(first / "config.json"), "-o", str(again), "--quiet"]) == 0
    assert capsys.readouterr().out.splitlines()[0].endswith(
        f"preset fast (the configuration of {first / 'config.json'})")
    repeated = json.loads((again / "config.json").read_text())
    assert {k: v for k, v in repeated.items() if k != "device"} == {k: v for k, v in written.items() if k != "device"}
    a = torch.load(first / "checkpoints" / "last.pt", weights_only=True)["model"]["params"]
    b = torch.load(again / "checkpoints" / "last.pt", weights_only=True)["model"]["params"]
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-6, msg=k)

    changed = tmp_path / "changed"
    assert cli.main(["train", "--config", str(first), "-o", str(changed), "--refine-every", "4", "--absgrad",
                     "--iterations", "2", "--quiet"]) == 0
    train = json.loads((changed / "config.json").read_text())["train"]
    assert train == {**written["train"], "refine_every": 4, "iterations": 2, "absgrad": True}


def test_config_refusals(synth_scene, tmp_path):
    path = tmp_path / "hand.json"
    path.write_text(json.dumps({"train": {"iterations": 3, "max_side": 24}}))
    fails(["train", "--config", str(path), "-o", str(tmp_path / "r")], f"--config {path} names no scene: give SCENE_DIR")
    fails(["train", str(synth_scene), "--config", str(path), "--preset", "fast", "-o", str(tmp_path / "r")],
          "--preset and --config do not combine")
    path.write_text(json.dumps({"train": {"iterations": "many"}}))
    fails(["train", str(synth_scene), "--config", str(path), "-o", str(tmp_path / "r")],
          f"{path}: TrainConfig.iterations must be <class 'int'>, got 'many'")
    fails(["train", str(synth_scene), "--config", str(tmp_path / "none.json"), "-o", str(tmp_path / "r")],
          f"configuration file {tmp_path / 'none.json'} does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hand.json"]


def test_resume_refuses_flags_it_would_ignore(render_run):
    before = (render_run / "config.json").read_text()
    fails(["train", "-o", str(render_run), "--resume", "--lr-means", "0.1", "--preset", "fast", "--sky", "off"],
          f"--resume continues {render_run} as its config.json says; --lr-means, --preset, --sky would not apply")
    assert (render_run / "config.json").read_text() == before


# ---------------------------------------------------------------------------- TensorBoard, eval's progress bar

def test_tensorboard_logs_the_metrics_rows_and_previews(synth_scene, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    assert cli.main(["train", str(synth_scene), "-o", str(run), "--preset", "fast", "--iterations", "4", "--max-side",
                     "32", "--log-every", "2", "--eval-every", "4", "--preview-every", "4", "--quiet", "--no-auto",
                     "--tensorboard"]) == 0
    events = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0, "scalars": 0}).Reload()
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    training, evaluation = [r for r in rows if "eval" not in r], [r for r in rows if "eval" in r]
    for key in ("total", "l1", "psnr", "gaussians"):
        logged = [(e.step, e.value) for e in events.Scalars(f"train/{key}")]
        assert logged == [(r["step"], pytest.approx(r[key], rel=1e-6)) for r in training], key
    for tag, value in (("eval/psnr", lambda r: r["eval"]["psnr"]), ("eval_train/ssim", lambda r: r["eval_train"]["ssim"]),
                       ("eval/gap", lambda r: r["gap"]), ("eval/regions/sky", lambda r: r["eval"]["regions"]["sky"])):
        assert [(e.step, e.value) for e in events.Scalars(tag)] == [
            (r["step"], pytest.approx(value(r), rel=1e-6)) for r in evaluation], tag
    assert [r["step"] for r in training] == [2, 4] and [r["step"] for r in evaluation] == [4]
    for name in ("step", "sky"):
        (image,) = events.Images(f"preview/{name}")
        with Image.open(run / "previews" / f"{name}_000004.png") as png:
            assert (image.step, image.width, image.height) == (4, *png.size)
    # resumed: the events up to the checkpoint stay, the steps after it are logged once
    assert cli.main(["train", "-o", str(run), "--resume", "--iterations", "6", "--quiet", "--tensorboard"]) == 0
    events = EventAccumulator(str(run / "tensorboard"), size_guidance={"scalars": 0}).Reload()
    assert [e.step for e in events.Scalars("train/total")] == [2, 4, 6]


def test_tensorboard_without_the_package_is_refused_before_the_run_starts(synth_scene, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    fails(["train", str(synth_scene), "-o", str(tmp_path / "run"), "--preset", "fast", "--no-auto", "--tensorboard"],
          "--tensorboard needs the tensorboard package: pip install 'warpsky[tensorboard]'")
    assert not (tmp_path / "run").exists()


def test_eval_shows_a_progress_bar(render_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(render_run, run)
    assert cli.main(["eval", str(run), "--no-lpips"]) == 0
    err = capsys.readouterr().err
    n = len(json.loads((run / "eval.json").read_text())["rows"])
    assert f"eval (test): 100%" in err and f"{n}/{n}" in err
    assert cli.main(["eval", str(run), "--no-lpips", "--quiet"]) == 0
    assert "eval (test)" not in capsys.readouterr().err


def test_the_module_line_runs_the_command_line():
    out = subprocess.run([sys.executable, "-m", "warpsky", "train"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert out.returncode == 2
    assert stderr_lines(out.stderr) == [
        "warpsky train: the following arguments are required: -o/--out (see warpsky train --help)"]
