"""`warpsky render`, `export-sky`, `export-ply` on a tiny trained run: frames, video, the explicit
sky as background and fine-sky input, interpolation endpoints, PLY and EXR round trips."""

import json

import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from PIL import Image

from warpsky import cli
from warpsky.config import preset, with_ablation
from warpsky.model import Baked, open_run
from warpsky.novel.cameras import orbit_cameras, read_cameras_json, scene_cameras
from warpsky.novel.sources import load_sky, photo_appearance, sky_appearance
from warpsky.ply import read_ply
from warpsky.skyio import direction_to_face_st, linear_to_srgb, read_cubemap, srgb_to_linear, write_cubemap
from warpsky.train.driver import train

#: linear-light colour of each face (+X, -X, +Y, -Y, +Z, -Z) of the test sky.
FACE_COLOURS = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9],
                         [0.9, 0.9, 0.1], [0.1, 0.9, 0.9], [0.9, 0.1, 0.9]], np.float32)


def face_sky(size: int, colours=FACE_COLOURS) -> np.ndarray:
    """[6,3,size,size] cubemap with one constant colour per face."""
    return np.ascontiguousarray(np.broadcast_to(colours[:, :, None, None], (6, 3, size, size)), dtype=np.float32)


def png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


@pytest.fixture(scope="module")
def opened(render_run):
    return open_run(render_run)


def photo(trainer, split="test", k=0):
    return trainer.scene.views[trainer.scene.indices(split)[k]].image_path


def test_render_appearance_writes_one_frame_per_test_view(render_run, opened, tmp_path):
    out = tmp_path / "out"
    assert cli.main(["render", str(render_run), "-o", str(out), "--appearance", str(photo(opened)), "--quiet"]) == 0
    tests = scene_cameras(opened.scene, "test")
    assert sorted(p.name for p in out.iterdir()) == [f"frame_{k:04d}.png" for k in range(len(tests))]
    # each frame is the baked render of the photo's appearance, as 8-bit
    baked = opened.model.bake(photo_appearance(opened, photo(opened)))
    for k, cam in enumerate(tests):
        expected = np.round(baked.render(cam)["image"].clamp(0, 1).numpy() * 255)
        assert np.abs(png(out / f"frame_{k:04d}.png").astype(float) - expected).max() <= 1, k


def test_orbit_interpolation_video_has_one_frame_per_step(render_run, opened, tmp_path):
    out = tmp_path / "out"
    a, b = photo(opened, "train", 0), photo(opened, "train", 1)
    assert cli.main(["render", str(render_run), "-o", str(out), "--embedding-from", str(a), "--to", str(b),
                     "--steps", "4", "--cameras", "orbit", "--quiet"]) == 0
    frames = [png(out / f"frame_{k:04d}.png") for k in range(4)]
    video = imageio.mimread(out / "video.mp4")
    assert len(video) == 4 and video[0].shape == frames[0].shape  # 32 x 24: even, no padding
    assert not (out / "frame_0004.png").exists()


def test_saved_cameras_are_the_rendered_ones_and_render_the_same_frames(render_run, opened, tmp_path):
    """``--save-cameras`` writes the cameras rendered (an orbit here, after ``--view``) in the
    JSON format ``--cameras`` reads; rendering that file gives the same frame bit for bit."""
    common = ["--appearance", str(photo(opened)), "--quiet"]
    saved = tmp_path / "orbit.json"
    assert cli.main(["render", str(render_run), "-o", str(tmp_path / "a"), "--cameras", "orbit", "--frames", "5",
                     "--view", "3", "--save-cameras", str(saved), *common]) == 0
    (cam,) = read_cameras_json(saved)
    orbit = orbit_cameras(opened.scene, 5)[3]
    assert cam["name"] == "orbit_0003" and (cam["width"], cam["height"]) == (orbit["width"], orbit["height"])
    torch.testing.assert_close(cam["viewmat"], orbit["viewmat"], rtol=0, atol=0)
    torch.testing.assert_close(cam["K"], orbit["K"], rtol=0, atol=0)
    assert cli.main(["render", str(render_run), "-o", str(tmp_path / "b"), "--cameras", str(saved), *common]) == 0
    np.testing.assert_array_equal(png(tmp_path / "b" / "frame_0000.png"), png(tmp_path / "a" / "frame_0000.png"))


def test_interpolation_endpoints_equal_the_photos_own_appearances(render_run, opened, tmp_path):
    a, b = photo(opened, "train", 0), photo(opened, "test", 0)
    run = lambda out, *src: cli.main(["render", str(render_run), "-o", str(tmp_path / out), *src,  # noqa: E731
                                      "--cameras", "test", "--view", "1", "--quiet"])
    run("ab", "--embedding-from", str(a), "--to", str(b), "--steps", "3")
    run("a", "--appearance", str(a))
    run("b", "--appearance", str(b))
    ab = [png(tmp_path / "ab" / f"frame_{k:04d}.png") for k in range(3)]
    np.testing.assert_array_equal(ab[0], png(tmp_path / "a" / "frame_0000.png"))
    np.testing.assert_array_equal(ab[2], png(tmp_path / "b" / "frame_0000.png"))
    assert (ab[1] != ab[0]).any() and (ab[1] != ab[2]).any()


def open_sky(cam: dict, alpha: torch.Tensor, L: int) -> tuple[np.ndarray, np.ndarray]:
    """(mask [H,W] of pixels with alpha = 0 whose ray is off the half-texel band along face edges,
    face index [H,W] of each pixel's ray), from warpsky.skyio's own direction -> face table."""
    from warpsky.models import pixel_ray_directions

    face, s, t = direction_to_face_st(pixel_ray_directions(cam["viewmat"], cam["K"], cam["width"], cam["height"]).numpy())
    inside = (np.minimum(s, t) > 1.0 / L) & (np.maximum(s, t) < 1 - 1.0 / L)
    return (alpha[..., 0] == 0).numpy() & inside, face


def sky_cameras(trainer) -> list[dict]:
    """Each training camera turned to look away from the scene and 40 degrees up (open sky)."""
    from warpsky.novel.cameras import look_at

    cams = scene_cameras(trainer.scene, "train")
    up = torch.nn.functional.normalize(-torch.stack([c["viewmat"][1, :3] for c in cams]).mean(0), dim=0)
    centre = trainer.scene.points.median(0).values
    out = []
    for c in cams:
        eye = -(c["viewmat"][:3, :3].T @ c["viewmat"][:3, 3])
        away = torch.nn.functional.normalize((eye - centre) - ((eye - centre) @ up) * up, dim=0)
        out.append({**c, "viewmat": look_at(eye, eye + away + 0.84 * up, up)})
    return out


def test_cubemap_is_the_background_where_alpha_is_zero(render_run, opened, tmp_path):
    L = opened.cfg.model.cubemap_size
    write_cubemap(tmp_path / "sky.exr", face_sky(L))
    baked = opened.model.bake(sky_appearance(opened, load_sky(tmp_path / "sky.exr", L)))
    cams = sky_cameras(opened)
    checked, faces = [], set()
    for cam in cams:
        out = baked.render(cam)
        image, alpha = out["image"], out["alpha"]
        empty, face = open_sky(cam, alpha, L)
        expected = linear_to_srgb(FACE_COLOURS)[face[empty]]
        np.testing.assert_allclose(image.numpy()[empty], expected, atol=1e-6)
        checked.append(int(empty.sum()))
        faces |= set(face[empty].tolist())
    assert sum(checked) > 0.25 * sum(c["width"] * c["height"] for c in cams), f"open-sky pixels per view: {checked}"
    assert len(faces) >= 2, faces
    # the command writes the same pixels (8-bit rounding of the photos' values)
    path = tmp_path / "cams.json"
    path.write_text(json.dumps([{"viewmat": c["viewmat"].tolist(), "K": c["K"].tolist(), "width": c["width"],
                                 "height": c["height"]} for c in cams[:1]]))
    out = tmp_path / "out"
    cli.main(["render", str(render_run), "-o", str(out), "--cubemap", str(tmp_path / "sky.exr"), "--cameras", str(path),
              "--quiet"])
    empty, face = open_sky(cams[0], baked.render(cams[0])["alpha"], L)
    expected = np.round(linear_to_srgb(FACE_COLOURS)[face[empty]] * 255).astype(np.uint8)
    np.testing.assert_array_equal(png(out / "frame_0000.png")[empty], expected)


def building_colours(run, sky: np.ndarray) -> torch.Tensor:
    """Gaussian colour (sky off) [H,W,3] of the first test view of ``run`` (a TrainedRun) under
    the explicit ``sky``."""
    app = sky_appearance(run, torch.from_numpy(linear_to_srgb(sky)))
    return run.model.bake(app).render(scene_cameras(run.scene, "test")[0], sky=False)["image"]


def test_cubemap_changes_the_building_through_the_fine_sky_encoder(synth_scene, opened, tmp_path):
    L = opened.cfg.model.cubemap_size
    warm, cold = face_sky(L, np.tile([[0.9, 0.5, 0.2]], (6, 1))), face_sky(L, np.tile([[0.1, 0.2, 0.9]], (6, 1)))
    under_warm, under_cold = building_colours(opened, warm), building_colours(opened, cold)
    # The colours are a deterministic function of the sky (the ablated model below gives exactly
    # the same colours under both skies), so any change far above float32 rounding is the fine
    # sky encoder at work; a 5-step model moves them by about 1e-4, not by much more.
    rounding = torch.finfo(torch.float32).eps * float(under_warm.abs().max())
    assert float((under_warm - under_cold).abs().max()) > 100 * rounding
    # without the fine sky encoder the sky does not reach the Gaussians: bit-identical colours
    cfg = with_ablation(preset("fast").replace(iterations=2, max_side=32), "no_fine_sky_encoder")
    train(synth_scene, tmp_path / "ablated", cfg, progress=False)
    ablated = open_run(tmp_path / "ablated")
    torch.testing.assert_close(building_colours(ablated, warm), building_colours(ablated, cold), rtol=0, atol=0)


def test_export_ply_round_trip_renders_like_the_model_without_sky(render_run, opened, tmp_path):
    path = tmp_path / "scene.ply"
    assert cli.main(["export-ply", str(render_run), "--appearance", str(photo(opened)), "-o", str(path)]) == 0
    baked = opened.model.bake(photo_appearance(opened, photo(opened)))
    g = read_ply(path)
    for name in ("means", "quats", "sh"):
        np.testing.assert_array_equal(g[name], getattr(baked, name).numpy())
    # log / logit stored as float32: read back within float32 rounding of those values
    np.testing.assert_allclose(g["scales"], baked.scales.numpy(), rtol=1e-6)
    np.testing.assert_allclose(g["opacities"], baked.opacities.numpy(), rtol=1e-6)
    from_ply = Baked(*(torch.from_numpy(g[k]) for k in ("means", "quats", "scales", "opacities", "sh")),
                     sh_degree=opened.model.sh_degree, sky=None, near_plane=opened.model.near_plane)
    cam = scene_cameras(opened.scene, "test")[0]
    model_rgb = baked.render(cam, sky=False)["image"]
    torch.testing.assert_close(from_ply.render(cam)["image"], model_rgb, rtol=0, atol=1e-5)
    # and the baked render is the model's own (differentiable) render of that appearance, sky composed
    app = photo_appearance(opened, photo(opened))
    view = {k: cam[k] for k in ("viewmat", "K", "width", "height")}
    rendered = opened.model.render(view, app)
    assert rendered["image"].requires_grad
    torch.testing.assert_close(opened.model.bake(app).render(view)["image"], rendered["image"].detach(), rtol=0, atol=0)


@pytest.mark.parametrize("layout", ["cross", "strip", "faces"])
def test_export_sky_writes_the_predicted_cubemap_in_linear_light(render_run, opened, tmp_path, layout):
    path = tmp_path / "sky.exr"
    assert cli.main(["export-sky", str(render_run), "--appearance", str(photo(opened)), "-o", str(path),
                     "--layout", layout]) == 0
    predicted = photo_appearance(opened, photo(opened)).sky_cubemap[0].numpy()
    np.testing.assert_array_equal(read_cubemap(path, layout), srgb_to_linear(predicted))


def test_sky_of_another_face_size_is_resized(tmp_path):
    write_cubemap(tmp_path / "small.exr", face_sky(8))
    resized = load_sky(tmp_path / "small.exr", 16).numpy()
    assert resized.shape == (6, 3, 16, 16)
    expected = np.broadcast_to(linear_to_srgb(FACE_COLOURS)[:, :, None, None], resized.shape)
    np.testing.assert_allclose(resized, expected, atol=1e-6)  # constant faces stay constant
