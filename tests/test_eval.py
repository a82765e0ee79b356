"""``warpsky eval``: eval.json / eval.md contents on a tiny run, both protocols, the metrics
(LPIPS through a stand-in network: no weights are downloaded)."""

import json
import sys
import types

import pytest
import torch

from command_line import fails
from warpsky import cli
from warpsky.config import preset
from warpsky.data.images import load_image
from warpsky.diagnostics import error_split
from warpsky.eval import evaluate_run
from warpsky.metrics import ALEXNET_WEIGHTS, lpips_metric, psnr, ssim, summarize
from warpsky.model import open_run
from warpsky.train.driver import train


@pytest.fixture(scope="module")
def tiny_run(synth_scene, tmp_path_factory):
    run = tmp_path_factory.mktemp("eval") / "run"
    train(synth_scene, run, preset("fast").replace(iterations=5, max_side=32), progress=False)
    return run


def test_eval_json_of_a_tiny_run(tiny_run, capsys):
    assert cli.main(["eval", str(tiny_run)]) == 0
    assert "| **mean** |" in capsys.readouterr().out
    report = json.loads((tiny_run / "eval.json").read_text())
    assert report["step"] == 5 and report["protocol"] == "full" and report["target"] == "truth/clean"
    assert [r["name"] for r in report["rows"]] == ["photo_000.png", "photo_005.png"]
    for key in ("psnr", "ssim"):
        assert report[key] == pytest.approx(sum(r[key] for r in report["rows"]) / 2)
        assert all(isinstance(r[key], float) for r in report["rows"])
    assert 5 < report["psnr"] < 40 and 0 < report["ssim"] < 1
    metric, note = lpips_metric(torch.device("cpu"))
    if metric is None:  # no lpips package or weights here: null, and the reason is written down
        assert report["lpips"] is None and report["lpips_note"] == note and note.startswith("LPIPS unavailable")
    else:
        assert report["lpips"] == pytest.approx(sum(r["lpips"] for r in report["rows"]) / 2) and note == ""
    assert report["render_fps"] > 0 and report["train_seconds"] > 0 and report["gaussians"] > 0
    assert not report["baseline"]
    table = (tiny_run / "eval.md").read_text()
    assert "photo_005.png" in table and "| **mean** |" in table


def test_half_protocol_scores_the_right_half(tiny_run):
    half = evaluate_run(tiny_run, half=True, with_lpips=False)
    assert half["protocol"] == "nerfw-half" and (tiny_run / "eval_half.json").is_file()
    assert half["lpips"] is None and "--no-lpips" in half["lpips_note"]
    # each row by hand: appearance from the left half of the photo and its masks, scored on the
    # right half of the render against the right half of the clean truth
    run = open_run(tiny_run)
    expected = []
    for i in run.scene.indices("test"):
        v = run.view(i)
        w = v["width"]
        with torch.no_grad():
            pred = run.model.render(v, run.model.view_appearance(v, colour_match=True, columns=slice(0, w // 2)))
            pred = pred["image"].clamp(0, 1)
        truth = load_image(run.scene.root / "truth" / "clean" / v["name"], (w, v["height"]))
        expected.append((psnr(pred[:, w // 2:], truth[:, w // 2:]), ssim(pred[:, w // 2:], truth[:, w // 2:])))
    assert [(r["psnr"], r["ssim"]) for r in half["rows"]] == [pytest.approx(e, rel=1e-6) for e in expected]
    photo = evaluate_run(tiny_run, target="photo", with_lpips=False)
    assert photo["target"] == "photo" and photo["psnr"] != evaluate_run(tiny_run, with_lpips=False)["psnr"]


def test_metrics_by_value():
    a = torch.zeros(8, 8, 3)
    b = torch.full((8, 8, 3), 0.1)
    assert psnr(a, b) == pytest.approx(20.0, rel=1e-5)  # MSE 0.01
    assert ssim(b, b) == pytest.approx(1.0, abs=1e-6)
    assert ssim(a, b) < 0.5
    assert summarize([{"psnr": 1.0, "ssim": 0.5, "lpips": None}, {"psnr": 3.0, "ssim": 0.7, "lpips": 0.2}]) == \
        {"psnr": 2.0, "ssim": pytest.approx(0.6), "lpips": None}


class StandInLPIPS(torch.nn.Module):
    """Stands in for ``lpips.LPIPS``: the mean absolute difference of its two inputs, which it
    records (they must be [1,3,H,W] in [-1,1])."""

    calls: list = []

    def __init__(self, net: str, verbose: bool):
        super().__init__()
        assert net == "alex" and verbose is False

    def forward(self, a, b):
        StandInLPIPS.calls.append((a, b))
        return (a - b).abs().mean().reshape(1, 1, 1, 1)


@pytest.fixture
def lpips_on_disk(monkeypatch, tmp_path):
    """A stand-in ``lpips`` package, and a file where torch's hub cache keeps the AlexNet weights."""
    monkeypatch.setitem(sys.modules, "lpips", types.SimpleNamespace(LPIPS=StandInLPIPS))
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    (tmp_path / "hub" / "checkpoints").mkdir(parents=True)
    (tmp_path / "hub" / "checkpoints" / ALEXNET_WEIGHTS).write_bytes(b"weights")
    StandInLPIPS.calls = []
    return tmp_path / "hub" / "checkpoints" / ALEXNET_WEIGHTS


def test_lpips_is_unavailable_without_the_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "lpips", None)  # import lpips raises ImportError
    assert lpips_metric(torch.device("cpu")) == (
        None, "LPIPS unavailable: the lpips package is not installed (pip install 'warpsky[lpips]')")


def test_lpips_is_unavailable_without_the_weights(lpips_on_disk):
    lpips_on_disk.unlink()
    metric, note = lpips_metric(torch.device("cpu"))
    assert metric is None and note == f"LPIPS unavailable: torchvision's AlexNet weights are not on disk ({lpips_on_disk})"
    assert StandInLPIPS.calls == []


def test_lpips_metric_feeds_the_network_nchw_images_in_minus_one_to_one(lpips_on_disk):
    metric, note = lpips_metric(torch.device("cpu"))
    assert note == ""
    a, b = torch.zeros(4, 6, 3), torch.full((4, 6, 3), 0.25)
    b[0, 0] = torch.tensor([1.0, 0.5, 0.0])
    assert metric(a, b) == pytest.approx(float((2 * b - 2 * a).abs().mean()))
    x, y = StandInLPIPS.calls[0]
    assert x.shape == y.shape == (1, 3, 4, 6)
    torch.testing.assert_close(x, torch.full((1, 3, 4, 6), -1.0))
    torch.testing.assert_close(y[0, :, 0, 0], torch.tensor([1.0, 0.0, -1.0]))
    assert not x.requires_grad


def test_eval_report_with_lpips(tiny_run, lpips_on_disk):
    report = evaluate_run(tiny_run)
    assert report["lpips_note"] == "" and len(StandInLPIPS.calls) == 2  # one per test photo, not the warm-up
    assert all(isinstance(r["lpips"], float) and r["lpips"] > 0 for r in report["rows"])
    assert report["lpips"] == pytest.approx(sum(r["lpips"] for r in report["rows"]) / 2)
    assert f"**{report['lpips']:.3f}**" in (tiny_run / "eval.md").read_text()


def test_eval_splits_each_view_by_region(tiny_run):
    report = evaluate_run(tiny_run, with_lpips=False)
    run = open_run(tiny_run)
    for row, i in zip(report["rows"], run.scene.indices("test")):
        v = run.view(i)
        with torch.no_grad():
            pred = run.model.render(v, run.model.view_appearance(v, colour_match=True))["image"].clamp(0, 1)
        truth = load_image(run.scene.root / "truth" / "clean" / v["name"], (v["width"], v["height"]))
        assert row["regions"] == error_split(pred, truth, {k: v[k] for k in ("sky", "static", "transient")})
        assert row["regions"]["all"] == pytest.approx(row["psnr"], abs=1e-4)
    assert report["regions"]["sky"] == pytest.approx(sum(r["regions"]["sky"] for r in report["rows"]) / 2)
    assert "PSNR by region" in (tiny_run / "eval.md").read_text()


def test_training_logs_the_train_test_gap(synth_scene, tmp_path):
    run = tmp_path / "run"
    train(synth_scene, run, preset("fast").replace(iterations=4, max_side=32, eval_every=2), progress=False)
    evals = [r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "eval" in r]
    assert [e["step"] for e in evals] == [2, 4]
    for e in evals:
        assert e["gap"] == pytest.approx(e["eval_train"]["psnr"] - e["eval"]["psnr"])
        assert 5 < e["eval_train"]["psnr"] < 40 and 5 < e["eval"]["psnr"] < 40


def test_eval_without_the_building_colour_match_writes_its_own_report(tiny_run, capsys):
    main = evaluate_run(tiny_run, with_lpips=False)
    assert main["building_colour_match"] is True
    assert cli.main(["eval", str(tiny_run), "--no-lpips", "--no-colour-match", "--quiet"]) == 0
    assert "building colour match off" in capsys.readouterr().out
    off = json.loads((tiny_run / "eval_no_colour_match.json").read_text())
    assert off["building_colour_match"] is False and (tiny_run / "eval_no_colour_match.md").is_file()
    assert json.loads((tiny_run / "eval.json").read_text())["psnr"] == main["psnr"]  # the main report stays
    run = open_run(tiny_run)
    for row, i in zip(off["rows"], run.scene.indices("test")):
        v = run.view(i)
        with torch.no_grad():
            pred = run.model.render(v, run.model.view_appearance(v))["image"].clamp(0, 1)
        truth = load_image(run.scene.root / "truth" / "clean" / v["name"], (v["width"], v["height"]))
        assert row["psnr"] == pytest.approx(psnr(pred, truth), rel=1e-6)
    assert off["psnr"] != main["psnr"]


def test_eval_at_another_image_size(tiny_run, capsys):
    """--max-side renders and scores at photos of that longer side, into its own report; at the
    training size it gives the training-size report's values."""
    own = evaluate_run(tiny_run, with_lpips=False)
    assert own["max_side"] is None and max(own["image_size"]) == 32
    same = evaluate_run(tiny_run, with_lpips=False, max_side=32)
    assert [r["psnr"] for r in same["rows"]] == [r["psnr"] for r in own["rows"]]
    assert cli.main(["eval", str(tiny_run), "--no-lpips", "--quiet", "--max-side", "48"]) == 0
    assert "images of 48x36 px" in capsys.readouterr().out
    at = json.loads((tiny_run / "eval_at48.json").read_text())
    assert at["max_side"] == 48 and at["image_size"] == [48, 36] and (tiny_run / "eval_at48.md").is_file()
    assert json.loads((tiny_run / "eval.json").read_text())["image_size"] == own["image_size"]  # the main report stays
    run = open_run(tiny_run, max_side=48)
    for row, i in zip(at["rows"], run.scene.indices("test")):
        v = run.view(i)
        assert (v["width"], v["height"]) == (48, 36) and row["size"] == [48, 36]
        with torch.no_grad():
            pred = run.model.render(v, run.model.view_appearance(v, colour_match=True))["image"].clamp(0, 1)
        truth = load_image(run.scene.root / "truth" / "clean" / v["name"], (48, 36))
        assert row["psnr"] == pytest.approx(psnr(pred, truth), rel=1e-6)
    full = evaluate_run(tiny_run, with_lpips=False, max_side=0)  # the generated photos' own size
    assert full["image_size"] == [64, 48] and (tiny_run / "eval_full_size.json").is_file()
    # a side above the photos' own: no photo is enlarged, so that is the full-size report
    (tiny_run / "eval_full_size.json").unlink()
    above = evaluate_run(tiny_run, with_lpips=False, max_side=500)
    assert above["image_size"] == [64, 48] and above["max_side"] == 0 and not (tiny_run / "eval_at500.json").exists()
    written = json.loads((tiny_run / "eval_full_size.json").read_text())["rows"]
    assert [r["psnr"] for r in written] == [r["psnr"] for r in full["rows"]]
    with pytest.raises(ValueError, match="max_side"):
        open_run(tiny_run, max_side=-1)
    fails(["eval", str(tiny_run), "--no-lpips", "--max-side", "-5"], "--max-side must be >= 0 (0: full size), got -5")
