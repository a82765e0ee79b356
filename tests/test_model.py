"""SplatModel: activations, render = bake + render, saving and loading on its own, opening run
folders (also of run format 1, from before the model object) without building a trainer."""

import dataclasses
import json
import os
import shutil

import pytest
import torch

from warpsky.model import SplatModel, open_model, open_run
from warpsky.models import SkyAwareModel
from warpsky.run_folder import RunFolderError
from warpsky.train.driver import train


@pytest.fixture(scope="module")
def run(render_run):
    return open_run(render_run)


def first_test_view(run) -> dict:
    return run.view(run.scene.indices("test")[0])


def same_model(a: SplatModel, b: SplatModel) -> None:
    assert a.params.keys() == b.params.keys() and (a.sh_degree, a.near_plane) == (b.sh_degree, b.near_plane)
    for k in a.params:
        assert torch.equal(a.params[k].detach(), b.params[k].detach()), k
    sa, sb = a.networks.state_dict(), b.networks.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_activated_are_the_rasterisers_inputs(run):
    m = run.model
    g = m.activated()
    p = m.params
    assert torch.equal(g["scales"], p["scales"].exp()) and torch.equal(g["opacities"], torch.sigmoid(p["opacities"]))
    assert g["means"] is p["means"] and g["quats"] is p["quats"]
    n, d = m.num_gaussians, m.sh_degree
    assert g["sh"].shape == (n, (d + 1) ** 2, 3) and torch.equal(g["sh"][:, :1], p["sh0"])
    assert g["scales"].requires_grad  # differentiable: training renders through it


def test_render_is_the_baked_render(run):
    m = run.model
    v = first_test_view(run)
    with torch.no_grad():
        app = m.view_appearance(v)
    out, baked = m.render(v, app), m.bake(app)
    assert out["image"].requires_grad and not baked.sh.requires_grad and not baked.means.requires_grad
    torch.testing.assert_close(baked.render(v)["image"], out["image"].detach(), rtol=0, atol=0)
    torch.testing.assert_close(baked.sky, app.sky_cubemap[0], rtol=0, atol=0)
    assert baked.background is None and baked.near_plane == m.near_plane and baked.sh_degree == m.sh_degree
    with pytest.raises(ValueError, match="appearance must be None exactly when"):
        m.render(v, None)


def test_appearance_from_columns_reads_only_those_columns_and_their_rays(run):
    from warpsky.models import pixel_ray_directions

    m = run.model
    v = first_test_view(run)
    cols = slice(3, v["width"] - 2)
    rays = pixel_ray_directions(v["viewmat"], v["K"], v["width"], v["height"], unit=False)[:, cols]
    with torch.no_grad():
        got = m.view_appearance(v, columns=cols)
        expected = m.appearance(v["image"][:, cols], v["sky"][:, cols], v["static"][:, cols], rays)
        whole = m.view_appearance(v)
        # pixels outside the columns do not count: changing them changes nothing
        scribbled = {**v, "image": v["image"].clone()}
        scribbled["image"][:, :3] = 1.0 - scribbled["image"][:, :3]
        again = m.view_appearance(scribbled, columns=cols)
    for name in ("l_s", "l_b", "l_sf", "sky_cubemap", "sky_gain"):
        assert torch.equal(getattr(got, name), getattr(expected, name)), name
        assert torch.equal(getattr(again, name), getattr(got, name)), name
    assert not torch.equal(whole.l_b, got.l_b)
    with pytest.raises(ValueError, match="pass the whole view and the columns"):
        m.view_appearance({**v, "image": v["image"][:, :4]})


def test_save_and_load_on_its_own(run, tmp_path):
    path = tmp_path / "models" / "scene.pt"
    run.model.save(path)
    assert os.listdir(path.parent) == ["scene.pt"]  # written under a temporary name, then renamed
    back = SplatModel.load(path)
    same_model(run.model, back)
    assert back.model_config == run.cfg.model and back.device == torch.device("cpu")
    v = first_test_view(run)
    with torch.no_grad():
        a, b = run.model.view_appearance(v), back.view_appearance(v)
        torch.testing.assert_close(back.render(v, b)["image"], run.model.render(v, a)["image"], rtol=0, atol=0)


def test_open_model_reads_only_the_model(render_run, run, tmp_path):
    same_model(open_model(render_run), run.model)
    assert run.step == 5 and run.train_seconds > 0
    # no scene needed: the near plane and SH degree are in the checkpoint
    moved = tmp_path / "moved"
    (moved / "checkpoints").mkdir(parents=True)
    config = json.loads((render_run / "config.json").read_text())
    (moved / "config.json").write_text(json.dumps({**config, "scene": str(tmp_path / "gone")}))
    shutil.copy(render_run / "checkpoints" / "last.pt", moved / "checkpoints" / "last.pt")
    same_model(open_model(moved), run.model)


def test_plain_3dgs_model_has_no_networks(tmp_path):
    torch.manual_seed(0)
    n = 20
    params = {"means": torch.randn(n, 3) + torch.tensor([0.0, 0.0, 4.0]), "quats": torch.randn(n, 4),
              "scales": torch.full((n, 3), -2.0), "opacities": torch.zeros(n), "sh0": torch.rand(n, 1, 3),
              "shN": torch.zeros(n, 3, 3)}
    m = SplatModel({k: torch.nn.Parameter(v) for k, v in params.items()}, None, sh_degree=1, near_plane=0.05)
    cam = {"viewmat": torch.eye(4), "K": torch.tensor([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]]), "width": 16, "height": 12}
    out = m.render(cam, None)
    assert out["image"].shape == (12, 16, 3) and (out["image"] <= out["alpha"] + 1e-6).all()  # over black
    assert m.view_appearance({"image": torch.zeros(12, 16, 3)}) is None and not m.has_sky and not m.models_appearance
    m.save(tmp_path / "plain.pt")
    back = SplatModel.load(tmp_path / "plain.pt")
    assert back.networks is None and back.model_config is None and (back.sh_degree, back.near_plane) == (1, 0.05)
    torch.testing.assert_close(back.render(cam, None)["image"], out["image"], rtol=0, atol=0)
    with pytest.raises(ValueError, match="differ in having networks"):
        m.load_state_dict({**m.state_dict(), "networks": SkyAwareModel().state_dict()})


def format_1_copy(render_run, root):
    """``render_run`` rewritten as a run folder of format 1 (before SplatModel): the Gaussians and
    the networks at the top level of the checkpoint, no SH degree or near plane."""
    (root / "checkpoints").mkdir(parents=True)
    config = json.loads((render_run / "config.json").read_text())
    (root / "config.json").write_text(json.dumps({**config, "version": 1}))
    state = torch.load(render_run / "checkpoints" / "last.pt", weights_only=True)
    model = state.pop("model")
    torch.save({**state, "version": 1, "params": model["params"], "model": model["networks"]},
               root / "checkpoints" / "last.pt")
    return root


def test_run_folder_of_format_1_opens_and_resumes(render_run, run, tmp_path):
    old = format_1_copy(render_run, tmp_path / "old")
    same_model(open_model(old), run.model)  # its near plane from the scene's cameras, its SH degree from the step
    opened = open_run(old)
    same_model(opened.model, run.model)
    assert opened.step == run.step
    trainer, _ = train(None, old, resume=True, iterations=6, progress=False)
    assert trainer.step == 6 and json.loads((old / "config.json").read_text())["version"] == 2
    assert torch.load(old / "checkpoints" / "last.pt", weights_only=True)["model"]["near_plane"] == run.model.near_plane


def test_bad_model_files_name_the_file(run, tmp_path):
    with pytest.raises(ValueError, match="no model file at .*absent.pt"):
        SplatModel.load(tmp_path / "absent.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt is not a warpsky model file"):
        SplatModel.load(tmp_path / "other.pt")
    run.model.save(tmp_path / "m.pt")
    data = torch.load(tmp_path / "m.pt", weights_only=True)
    torch.save({**data, "version": 7}, tmp_path / "m.pt")
    with pytest.raises(ValueError, match="m.pt is model format 7"):
        SplatModel.load(tmp_path / "m.pt")
    with pytest.raises(RunFolderError, match="config.json is missing"):
        open_model(tmp_path)


@pytest.mark.parametrize("damage", ["empty", "truncated", "cut_tail", "text"])
def test_damaged_checkpoint_and_model_files_name_the_file(render_run, tmp_path, damage):
    """A checkpoint or model file cut short by a full disk, or replaced by another file, raises
    one RunFolderError naming it, whatever exception torch.load raises for that damage (EOFError,
    RuntimeError, OSError, KeyError)."""
    good = (render_run / "checkpoints" / "last.pt").read_bytes()
    damaged = {"empty": b"", "truncated": good[:len(good) // 2], "cut_tail": good[:-30], "text": b"not a checkpoint\n"}[damage]
    copy = tmp_path / "run"
    shutil.copytree(render_run, copy)
    (copy / "checkpoints" / "last.pt").write_bytes(damaged)
    with pytest.raises(RunFolderError, match=r"last\.pt cannot be read as a warpsky checkpoint: truncated, damaged"):
        open_run(copy)
    (tmp_path / "m.pt").write_bytes(damaged)
    with pytest.raises(RunFolderError, match=r"m\.pt cannot be read as a warpsky model file: truncated, damaged"):
        SplatModel.load(tmp_path / "m.pt")


def test_appearance_of_given_codes(run):
    """``codes`` replace the encoders' embeddings (a test-time fit); the sky colour match is then
    that of the given l_s on the photo's columns."""
    from warpsky.models import pixel_ray_directions, sky_gain
    from warpsky.ops.cubemap import cubemap_lookup

    m = run.model
    v = first_test_view(run)
    cols = slice(0, v["width"] // 2)
    with torch.no_grad():
        own = m.view_appearance(v, colour_match=True, columns=cols)
        again = m.view_appearance(v, colour_match=True, columns=cols, codes=(own.l_s, own.l_b))
        for name in ("l_s", "l_b", "l_sf", "sky_cubemap", "sky_gain", "colour_gain", "colour_offset"):
            assert torch.equal(getattr(again, name), getattr(own, name)), name
        l_s, l_b = own.l_s + 0.1, own.l_b - 0.1
        moved = m.view_appearance(v, columns=cols, codes=(l_s, l_b))
        assert torch.equal(moved.l_s, l_s) and torch.equal(moved.l_b, l_b)
        rays = pixel_ray_directions(v["viewmat"], v["K"], v["width"], v["height"])[:, cols]
        raw = m.networks.sky(l_s)[0]
        predicted = cubemap_lookup(rays.reshape(-1, 3), raw.contiguous()).reshape(rays.shape)
        expected = sky_gain(v["image"][None, :, cols], predicted[None], v["sky"][None, :, cols])
        torch.testing.assert_close(moved.sky_gain, expected)
        assert not torch.equal(moved.sky_gain, own.sky_gain)
    with pytest.raises(ValueError, match=rf"l_s must be \[B, {m.networks.sky_embedding_dim}\]"):
        m.view_appearance(v, codes=(own.l_s[:, :5], own.l_b))
    with pytest.raises(ValueError, match="codes are of 2 images, the photos 1"):
        m.view_appearance(v, codes=(own.l_s.repeat(2, 1), own.l_b.repeat(2, 1)))


def test_building_colour_match_fits_the_render_to_the_photo_on_its_static_pixels(run):
    from warpsky.models import colour_fit
    from warpsky.models.appearance import affine_colors
    from warpsky.novel.sources import mix

    m = run.model
    v = first_test_view(run)
    with torch.no_grad():
        plain, matched = m.view_appearance(v), m.view_appearance(v, colour_match=True)
        assert plain.colour_gain is None and matched.colour_gain.shape == matched.colour_offset.shape == (1, 3)
        out = m.render(v, plain)
        before, rgb, alpha = out["image"], out["rgb"], out["alpha"]
        gain, offset = colour_fit(v["image"][None], rgb[None], alpha[None], (before - rgb)[None], v["static"][None])
        assert torch.equal(matched.colour_gain, gain) and torch.equal(matched.colour_offset, offset)
        after = m.render(v, matched)["image"]
        # every Gaussian's colour c moved to gain c + offset (test_models: affine_colors), the sky unchanged
        torch.testing.assert_close(m.bake(matched).sh, affine_colors(m.bake(plain).sh, gain[0], offset[0]))
        assert torch.equal(m.bake(matched).sky, m.bake(plain).sky)
        static = v["static"].bool()
        err = lambda x: float((x[static] - v["image"][static]).pow(2).mean())  # noqa: E731
        assert err(after) < err(before)
        # the half protocol: fitted on the left columns only
        cols = slice(0, v["width"] // 2)
        left = {k: v[k][:, cols] for k in ("image", "sky", "static")}
        half = m.view_appearance(v, colour_match=True, columns=cols)
        out = {k: t[None, :, cols] for k, t in m.render(v, m.view_appearance(v, columns=cols)).items() if k != "meta"}
        expected = colour_fit(left["image"][None], out["rgb"], out["alpha"], out["image"] - out["rgb"], left["static"][None])
        torch.testing.assert_close(half.colour_gain, expected[0])
        # an interpolation mixes the fits; the switch turns the match off
        mid = mix(m, plain, matched, 0.5)
        assert mid.colour_gain is None
        mid = mix(m, matched, half, 0.25)
        torch.testing.assert_close(mid.colour_gain, 0.75 * matched.colour_gain + 0.25 * half.colour_gain)
    off = SplatModel(m.params, SkyAwareModel(dataclasses.replace(m.model_config, building_colour_match=False)),
                     m.sh_degree, m.near_plane)
    off.networks.load_state_dict(m.networks.state_dict())
    with torch.no_grad():
        assert off.view_appearance(v, colour_match=True).colour_gain is None
