"""Test-time fit of a held-out photo's appearance codes (warpsky.appearance_fit) and
`warpsky eval --half --fit-appearance STEPS`: 0 steps is the feed-forward half protocol, the
fit lowers the left half's loss and moves no model parameter, the right half never reaches it,
bad flags and runs without codes are refused, and the flags reach the report."""

import dataclasses
import json
import shutil

import pytest
import torch

from command_line import fails
from warpsky import cli
from warpsky.appearance_fit import AppearanceFit, columns_loss, fit_codes, require_codes
from warpsky.config import as_baseline, preset
from warpsky.data.images import load_image
from warpsky.eval import evaluate_run, evaluate_views
from warpsky.losses import photometric_loss
from warpsky.metrics import psnr, ssim
from warpsky.model import SplatModel, open_run
from warpsky.models import SkyAwareModel
from warpsky.train.driver import train

#: steps and rate of the fits below: enough for a clear drop of the loss on the tiny run
STEPS, RATE = 8, 0.1


@pytest.fixture(scope="module")
def fit_run(render_run, tmp_path_factory):
    """A copy of the session's tiny run (fast preset, 32 x 24 px, 5 steps), for its reports."""
    run = tmp_path_factory.mktemp("fit") / "run"
    shutil.copytree(render_run, run)
    return run


@pytest.fixture(scope="module")
def opened(fit_run):
    return open_run(fit_run)


@pytest.fixture
def device_run(device, synth_scene, tmp_path, request):
    """The tiny run on the CPU; on another device a tiny run trained there (the session's run
    trains with Warp's CPU kernels, which a Warp built without its CPU compiler lacks)."""
    if device.type == "cpu":
        return request.getfixturevalue("fit_run")
    run = tmp_path / "run"
    train(synth_scene, run, preset("fast").replace(iterations=5, max_side=32), preset="fast", device=str(device),
          progress=False)
    return run


def held_out_views(run) -> list[dict]:
    return [run.view(i) for i in run.scene.indices("test")]


def left(view: dict) -> slice:
    return slice(0, view["width"] // 2)


def fit_of(run, steps: int = STEPS, rate: float = RATE) -> AppearanceFit:
    return AppearanceFit(steps, rate, run.cfg.loss)


def test_zero_steps_is_the_feed_forward_half_protocol(opened, fit_run):
    model, views = opened.model, held_out_views(opened)
    plain = evaluate_views(model, views, opened.scene.root, half=True)
    zero = evaluate_views(model, views, opened.scene.root, half=True, fit=fit_of(opened, 0))
    assert [r["psnr"] for r in zero] == [r["psnr"] for r in plain]
    assert [r["ssim"] for r in zero] == [r["ssim"] for r in plain]
    assert [r["regions"] for r in zero] == [r["regions"] for r in plain]
    for v, row in zip(views, zero):
        with torch.no_grad():
            start = model.view_appearance(v, columns=left(v))
            image = model.render(v, start)["image"][:, left(v)]
            by_hand = photometric_loss(image, v["image"][:, left(v)], v["transient"][:, left(v)], opened.cfg.loss)
        assert row["fit_loss_before"] == row["fit_loss_after"] == float(by_hand) and 0.05 < float(by_hand) < 1
        fitted = fit_codes(model, v, fit_of(opened, 0), left(v))
        assert torch.equal(fitted.l_s, start.l_s) and torch.equal(fitted.l_b, start.l_b)
    # and 0 steps is off for evaluate_run: the plain report, under its own name
    report = evaluate_run(fit_run, half=True, with_lpips=False, fit_steps=0)
    assert "fit_appearance" not in report and [r["psnr"] for r in report["rows"]] == [r["psnr"] for r in plain]
    assert "fit_loss_before" not in report["rows"][0] and not list(fit_run.glob("eval_half_fit*"))


def test_the_fit_lowers_the_left_half_loss_and_moves_no_parameter(device_run, device):
    opened = open_run(device_run, device)
    model = opened.model
    saved = {name: p.detach().clone() for name, p in model.named_parameters()}
    assert len(saved) > 10 and all(p.requires_grad for _, p in model.named_parameters())
    for v in held_out_views(opened):
        with torch.no_grad():
            start = model.view_appearance(v, columns=left(v))
        fitted = fit_codes(model, v, fit_of(opened), left(v))
        assert fitted.loss_after < 0.999 * fitted.loss_before, v["name"]  # down by more than rounding
        with torch.no_grad():
            assert fitted.loss_after == float(columns_loss(model, v, fitted.codes, left(v), opened.cfg.loss))
        assert not torch.equal(fitted.l_s, start.l_s) and not torch.equal(fitted.l_b, start.l_b)
        assert not fitted.l_s.requires_grad and fitted.l_s.device == model.device
        # Adam's first step moves each code entry by the rate against its gradient's sign
        codes = [c.detach().clone().requires_grad_(True) for c in (start.l_s, start.l_b)]
        with torch.enable_grad():
            grads = torch.autograd.grad(columns_loss(model, v, tuple(codes), left(v), opened.cfg.loss), codes)
        one = fit_codes(model, v, fit_of(opened, 1), left(v))
        for got, code, g in zip(one.codes, codes, grads):
            torch.testing.assert_close(got, code.detach() - RATE * g / (g.abs() + 1e-8))
    for name, p in model.named_parameters():
        assert torch.equal(p.detach(), saved[name]), name
        assert p.grad is None, name


def test_the_right_half_does_not_reach_the_fit(opened):
    model = opened.model
    v = held_out_views(opened)[0]
    w = v["width"]

    def scribbled(columns: slice) -> dict:
        out = dict(v)
        for k in ("image", "sky", "static", "transient"):
            out[k] = v[k].clone()
            out[k][:, columns] = 1.0 - out[k][:, columns]
        return out

    fitted = fit_codes(model, v, fit_of(opened), left(v))
    right = fit_codes(model, scribbled(slice(w // 2, None)), fit_of(opened), left(v))
    assert torch.equal(right.l_s, fitted.l_s) and torch.equal(right.l_b, fitted.l_b)
    assert (right.loss_before, right.loss_after) == (fitted.loss_before, fitted.loss_after)
    # the left half does reach it
    other = fit_codes(model, scribbled(slice(0, w // 2)), fit_of(opened), left(v))
    assert not torch.equal(other.l_b, fitted.l_b) and other.loss_before != fitted.loss_before


def test_bad_flags_and_runs_without_codes_are_refused(opened, fit_run, synth_scene, tmp_path):
    with pytest.raises(ValueError, match="--fit-appearance needs --half"):
        evaluate_run(fit_run, with_lpips=False, fit_steps=STEPS)
    with pytest.raises(ValueError, match="--fit-appearance needs --half"):
        evaluate_views(opened.model, [], opened.scene.root, half=False, fit=fit_of(opened))
    for steps in (-1, 2.5, True):
        with pytest.raises(ValueError, match=r"--fit-appearance must be a whole number of steps >= 0 \(0: no fit\)"):
            evaluate_run(fit_run, half=True, with_lpips=False, fit_steps=steps)
    for rate in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="--fit-rate must be a finite number > 0"):
            evaluate_run(fit_run, half=True, with_lpips=False, fit_steps=STEPS, fit_rate=rate)
    assert not list(fit_run.glob("eval_half_fit*"))
    fails(["eval", str(fit_run), "--fit-appearance", "3", "--no-lpips"],
          "--fit-appearance needs --half: under the full protocol the appearance would be fitted to the very pixels")
    fails(["eval", str(fit_run), "--half", "--fit-appearance", "-2", "--no-lpips"],
          "--fit-appearance must be a whole number of steps >= 0 (0: no fit), got -2")
    fails(["eval", str(fit_run), "--half", "--fit-appearance", "3", "--fit-rate", "0", "--no-lpips"],
          "--fit-rate must be a finite number > 0, got 0.0")
    fails(["eval", str(fit_run), "--half", "--fit-rate", "0.1", "--no-lpips"],
          "--fit-rate sets the rate of --fit-appearance STEPS, which is not given")
    # a plain 3DGS run has no codes: refused before anything is written
    baseline = tmp_path / "baseline"
    train(synth_scene, baseline, as_baseline(preset("fast").replace(iterations=2, max_side=32)), preset="fast",
          progress=False)
    fails(["eval", str(baseline), "--half", "--fit-appearance", "3", "--no-lpips", "--quiet"],
          "--fit-appearance fits a photo's appearance codes, and this run has none (plain 3DGS, trained with --baseline)")
    assert not list(baseline.glob("eval*"))
    # nor has a masks-only model
    m = opened.model
    masks_only = SplatModel(m.params, SkyAwareModel(dataclasses.replace(m.model_config, appearance_model=False)),
                            m.sh_degree, m.near_plane)
    with pytest.raises(ValueError, match=r"this run has none \(masks only: appearance_model off\)"):
        require_codes(masks_only)
    with pytest.raises(ValueError, match="this run has none"):
        fit_codes(masks_only, held_out_views(opened)[0], fit_of(opened), slice(0, 16))


def test_the_cli_flags_reach_the_report(fit_run, opened, capsys):
    plain = evaluate_run(fit_run, half=True, with_lpips=False)
    assert cli.main(["eval", str(fit_run), "--half", "--fit-appearance", str(STEPS), "--fit-rate", str(RATE),
                     "--no-lpips", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert f"nerfw-half protocol, appearance codes fitted to the left half ({STEPS} Adam steps at rate {RATE})" in out
    assert "| photo | PSNR | SSIM | LPIPS | left-half loss, encoders | fitted |" in out
    report = json.loads((fit_run / f"eval_half_fit{STEPS}.json").read_text())
    assert report["fit_appearance"] == {"steps": STEPS, "rate": RATE} and report["protocol"] == "nerfw-half"
    assert (fit_run / f"eval_half_fit{STEPS}.md").read_text() == out
    assert json.loads((fit_run / "eval_half.json").read_text())["rows"] == plain["rows"]  # the main report stays
    # each row by hand: the codes fitted to the left half, the building colour match under them,
    # the right half scored against the clean truth
    for row, v in zip(report["rows"], held_out_views(opened)):
        fitted = fit_codes(opened.model, v, fit_of(opened), left(v))
        assert (row["fit_loss_before"], row["fit_loss_after"]) == (fitted.loss_before, fitted.loss_after)
        assert row["fit_loss_after"] < row["fit_loss_before"] and row["fit_seconds"] > 0
        with torch.no_grad():
            app = opened.model.view_appearance(v, colour_match=True, columns=left(v), codes=fitted.codes)
            pred = opened.model.render(v, app)["image"].clamp(0, 1)
        assert app.colour_gain is not None
        w = v["width"]
        truth = load_image(opened.scene.root / "truth" / "clean" / v["name"], (w, v["height"]))
        assert row["psnr"] == pytest.approx(psnr(pred[:, w // 2:], truth[:, w // 2:]), rel=1e-6)
        assert row["ssim"] == pytest.approx(ssim(pred[:, w // 2:], truth[:, w // 2:]), rel=1e-6)
    assert [r["psnr"] for r in report["rows"]] != [r["psnr"] for r in plain["rows"]]
