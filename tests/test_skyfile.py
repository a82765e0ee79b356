"""Sky files: EXR layouts, cube orientation, equirect conversion, sRGB curve, bad input."""

import os

import numpy as np
import OpenEXR
import pytest
from PIL import Image

from warpsky.atomic import atomic_target
from warpsky.skyio import (
    direction_to_face_st,
    equirect_to_cubemap,
    face_paths,
    face_st_to_direction,
    linear_to_srgb,
    read_cubemap,
    read_equirect,
    srgb_to_linear,
    texel_directions,
    write_cubemap,
    write_preview_png,
)
from warpsky.skyio.equirect import sample_equirect
from warpsky.skyio.exr import read_exr_rgb, write_exr_rgb

# The OpenGL cube-map table inverted by hand: the direction (before normalising) at face
# coordinates a = 2s - 1, b = 2t - 1, for +X, -X, +Y, -Y, +Z, -Z.
SPEC_DIRECTIONS = [
    lambda a, b: (1, -b, -a),
    lambda a, b: (-1, -b, a),
    lambda a, b: (a, 1, b),
    lambda a, b: (a, -1, -b),
    lambda a, b: (a, -b, 1),
    lambda a, b: (-a, -b, -1),
]


def random_cube(size=5, seed=0):
    return np.random.default_rng(seed).uniform(0, 50, size=(6, 3, size, size)).astype(np.float32)


def only_files(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("layout", ["cross", "strip", "faces"])
def test_exr_round_trip_float32_bit_exact(tmp_path, layout):
    cube = random_cube()
    write_cubemap(tmp_path / "sky.exr", cube, layout=layout)
    np.testing.assert_array_equal(read_cubemap(tmp_path / "sky.exr", layout=layout), cube)
    np.testing.assert_array_equal(read_cubemap(tmp_path / "sky.exr"), cube)  # layout detected
    expected = [os.path.basename(p) for p in face_paths("sky.exr")] if layout == "faces" else ["sky.exr"]
    assert only_files(tmp_path) == sorted(expected)  # no temporary files left


@pytest.mark.parametrize("layout", ["cross", "strip", "faces"])
def test_exr_round_trip_half_rounds_to_half(tmp_path, layout):
    cube = random_cube()
    write_cubemap(tmp_path / "sky.exr", cube, layout=layout, half=True)
    back = read_cubemap(tmp_path / "sky.exr", layout=layout)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, cube.astype(np.float16).astype(np.float32))


def test_file_layouts_place_faces_as_documented(tmp_path):
    size = 3
    cube = np.broadcast_to(np.arange(1, 7, dtype=np.float32)[:, None, None, None], (6, 3, size, size))
    write_cubemap(tmp_path / "cross.exr", cube, layout="cross")
    write_cubemap(tmp_path / "strip.exr", cube, layout="strip")
    write_cubemap(tmp_path / "f.exr", cube, layout="faces")
    cross = read_exr_rgb(tmp_path / "cross.exr")[::size, ::size, 0]
    assert cross.shape == (3, 4)
    # row 0: +Y over +Z; row 1: -X +Z +X -Z; row 2: -Y under +Z
    np.testing.assert_array_equal(cross, [[0, 3, 0, 0], [2, 5, 1, 6], [0, 4, 0, 0]])
    np.testing.assert_array_equal(read_exr_rgb(tmp_path / "strip.exr")[0, ::size, 0], [1, 2, 3, 4, 5, 6])
    assert [os.path.basename(p) for p in face_paths(tmp_path / "f.exr")] == [
        "f_px.exr", "f_nx.exr", "f_py.exr", "f_ny.exr", "f_pz.exr", "f_nz.exr",
    ]  # fmt: skip
    for value, name in enumerate(face_paths(tmp_path / "f.exr"), start=1):
        assert (read_exr_rgb(name) == value).all()


def test_texel_directions_follow_the_opengl_table():
    size = 4
    dirs = texel_directions(size)
    assert dirs.shape == (6, size, size, 3)
    for face, spec in enumerate(SPEC_DIRECTIONS):
        for row, col in [(0, 0), (1, 3), (3, 2)]:
            a, b = 2 * (col + 0.5) / size - 1, 2 * (row + 0.5) / size - 1
            expected = np.array(spec(a, b), dtype=np.float64)
            np.testing.assert_allclose(dirs[face, row, col], expected / np.linalg.norm(expected), atol=1e-15)


def test_direction_to_face_st_inverts_face_st_to_direction():
    rng = np.random.default_rng(1)
    s, t = rng.uniform(0.01, 0.99, size=(2, 100))
    for face in range(6):
        f, s2, t2 = direction_to_face_st(face_st_to_direction(face, s, t) * 3.0)
        assert (f == face).all()
        np.testing.assert_allclose(s2, s, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-12)
    # the axes themselves land on the face centres
    f, s, t = direction_to_face_st(np.array([[1, 0, 0], [0, -2, 0], [0, 0, -1]], dtype=float))
    np.testing.assert_array_equal(f, [0, 3, 5])
    np.testing.assert_array_equal(s, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(t, [0.5, 0.5, 0.5])


def test_bright_texel_lands_where_its_direction_says(tmp_path):
    size, face, row, col = 8, 2, 1, 6  # +Y, near the -Z edge and the +X side
    cube = np.zeros((6, 3, size, size), np.float32)
    cube[face, :, row, col] = 100.0
    write_cubemap(tmp_path / "sky.exr", cube, layout="cross")
    back = read_cubemap(tmp_path / "sky.exr")
    f, r, c = np.unravel_index(np.argmax(back[:, 0]), (6, size, size))
    assert (f, r, c) == (face, row, col)
    d = texel_directions(size)[f, r, c]
    # +Y: sc = +rx, tc = +rz, so s > 1/2 means +x and t < 1/2 means -z
    assert d[1] > abs(d[0]) and d[1] > abs(d[2]) and d[0] > 0 and d[2] < 0
    f2, s, t = direction_to_face_st(d)
    assert (int(f2), int(t * size), int(s * size)) == (face, row, col)


def spot_panorama(height, azimuth_deg, elevation_deg, value=10.0, radius=2):
    """A panorama with a (2 radius + 1)^2 block of ``value`` centred on the pixel at the given angles."""
    width = 2 * height
    pano = np.zeros((height, width, 3), np.float32)
    j = int((azimuth_deg / 360.0 + 0.5) * width)
    i = int((0.5 - elevation_deg / 180.0) * height)
    pano[i - radius : i + radius + 1, j - radius : j + radius + 1] = value
    return pano


def test_equirect_spot_lands_on_expected_face_and_texel():
    size, az, el = 16, 30.0, 20.0
    cube = equirect_to_cubemap(spot_panorama(256, az, el), size)
    assert cube.shape == (6, 3, size, size) and cube.dtype == np.float32
    # defaults: right = +X, up = -Y, forward = +Z
    a, e = np.radians(az), np.radians(el)
    d = np.array([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)])
    face, s, t = direction_to_face_st(d)
    assert int(face) == 4  # +Z
    row, col = int(t * size), int(s * size)
    # +Z: sc = +rx (right of centre), tc = -ry (-Y is up, so the sky is in the bottom half)
    assert col > size // 2 and row > size // 2
    np.testing.assert_array_equal(cube[face, :, row, col], [10.0, 10.0, 10.0])
    bright = np.argwhere(cube[:, 0] > 0)
    assert (bright[:, 0] == face).all() and len(bright) <= 4


@pytest.mark.parametrize("up, face", [(None, 3), ((0, 0, 1), 4), ((1, 0, 0), 0)])
def test_equirect_zenith_goes_to_the_up_face(up, face):
    pano = np.zeros((32, 64, 3), np.float32)
    pano[:4] = 1.0  # elevation above 67.5 degrees
    kwargs = {} if up is None else {"up": up, "forward": (0, 1, 0)}
    cube = equirect_to_cubemap(pano, 9, **kwargs)
    assert (cube[face, :, 4, 4] == 1.0).all()  # face centre
    others = [f for f in range(6) if f != face]
    assert (cube[others, :, 4, 4] == 0.0).all()


def test_equirect_seam_wraps():
    height = 16
    pano = np.zeros((height, 2 * height, 3), np.float32)
    pano[:, -1] = 1.0  # last column, just left of the seam
    pano[:, 0] = 3.0  # first column, just right of it
    cube = equirect_to_cubemap(pano, 9)
    # -Z face centre looks straight back (azimuth 180): half way between the two columns
    np.testing.assert_allclose(cube[5, :, 4, 4], [2.0, 2.0, 2.0], rtol=1e-6)
    # either side of the seam (W = 32, x = u W - 0.5): u = 1/128 is x = -1/4, u = 1 - 1/128 is x = 31.25
    u = np.array([0.0, 1 / 128, 1 - 1 / 128, 1.0])
    np.testing.assert_allclose(sample_equirect(pano, u, np.full(4, 0.5))[:, 0], [2.0, 2.5, 1.5, 2.0], rtol=1e-6)


def test_read_equirect(tmp_path):
    pano = spot_panorama(16, 0.0, 0.0)
    write_exr_rgb(tmp_path / "pano.exr", pano)
    np.testing.assert_array_equal(read_equirect(tmp_path / "pano.exr"), pano)
    write_exr_rgb(tmp_path / "square.exr", pano[:, :16])
    with pytest.raises(ValueError, match="square.exr.*2:1"):
        read_equirect(tmp_path / "square.exr")


def test_srgb_known_values():
    assert abs(float(linear_to_srgb(0.5)) - 0.735357) < 1e-6
    assert abs(float(srgb_to_linear(0.5)) - 0.214041) < 1e-6
    np.testing.assert_array_equal(linear_to_srgb(np.array([0.0, 1.0])), [0.0, 1.0])
    # the knee: the straight segment 12.92 x meets the power law at 0.0031308
    knee = 0.0031308
    assert float(linear_to_srgb(knee)) == np.float32(12.92 * knee)
    assert abs((1.055 * knee ** (1 / 2.4) - 0.055) - 12.92 * knee) < 1e-7
    assert float(linear_to_srgb(0.001)) == np.float32(0.01292)
    assert float(srgb_to_linear(0.04045)) == np.float32(0.04045 / 12.92)


def test_srgb_round_trip():
    x = np.linspace(0, 1, 10001, dtype=np.float32)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-6)
    codes = np.arange(256)
    assert (np.round(linear_to_srgb(srgb_to_linear(codes / 255.0)) * 255).astype(int) == codes).all()


def test_preview_png(tmp_path):
    cube = random_cube(size=4) / 50.0
    cube[0, :, 0, 0] = 1.0
    write_preview_png(tmp_path / "clip.png", cube, operator="clip")
    write_preview_png(tmp_path / "tone.png", cube)
    assert only_files(tmp_path) == ["clip.png", "tone.png"]
    with Image.open(tmp_path / "tone.png") as im:
        assert im.mode == "RGB" and im.size == (16, 12)
        # +X sits at cross cell (2, 1); Reinhard maps 1 to 1/2, sRGB 0.7354, code 188
        assert im.getpixel((8, 4)) == (188, 188, 188)
    codes = np.round(linear_to_srgb(cube) * 255) / 255
    np.testing.assert_array_equal(read_cubemap(tmp_path / "clip.png"), srgb_to_linear(codes))


def write_channels(path, channels):
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels) as f:
        f.write(str(path))
    return path


@pytest.mark.parametrize(
    "case, layout, fault",
    [
        ("cross_width", None, "neither a cross"),
        ("cross_explicit", "cross", "square faces"),
        ("strip_not_square", "strip", "square faces"),
        ("missing_g", None, "missing EXR channel(s) G"),
        ("nan", None, "NaN or infinite"),
        ("negative", None, "negative"),
        ("not_exr", None, "not a readable OpenEXR"),
        ("equirect", None, "equirectangular"),
    ],
)
def test_bad_cubemap_files(tmp_path, case, layout, fault):
    path = tmp_path / f"bad_{case}.exr"
    good = np.ones((12, 16, 3), np.float32)  # a 4 x 3 cross with L = 4
    if case == "cross_width":
        write_exr_rgb(path, good[:, :15])
    elif case == "cross_explicit":
        write_exr_rgb(path, np.ones((9, 16, 3), np.float32))
    elif case == "strip_not_square":
        write_exr_rgb(path, np.ones((5, 24, 3), np.float32))
    elif case == "missing_g":
        write_channels(path, {"R": good[..., 0], "B": good[..., 2]})
    elif case == "nan":
        good[3, 5, 1] = np.nan
        write_exr_rgb(path, good)
    elif case == "negative":
        good[3, 5, 1] = -0.5
        write_exr_rgb(path, good)
    elif case == "not_exr":
        path.write_bytes(b"not an exr")
    elif case == "equirect":
        write_exr_rgb(path, np.ones((8, 16, 3), np.float32))
    with pytest.raises(ValueError, match=f"bad_{case}.exr") as err:
        read_cubemap(path, layout=layout)
    assert fault in str(err.value)


def test_bad_face_files(tmp_path):
    cube = random_cube(size=4)
    write_cubemap(tmp_path / "sky.exr", cube, layout="faces")
    write_exr_rgb(tmp_path / "sky_py.exr", np.ones((4, 3, 3), np.float32))
    with pytest.raises(ValueError, match="sky_py.exr.*must be square"):
        read_cubemap(tmp_path / "sky.exr", layout="faces")
    write_exr_rgb(tmp_path / "sky_py.exr", np.ones((5, 5, 3), np.float32))
    with pytest.raises(ValueError, match="sky_py.exr.*5x5, the \\+X face is 4x4"):
        read_cubemap(tmp_path / "sky.exr")


@pytest.mark.parametrize(
    "cube, fault",
    [
        (np.zeros((6, 3, 4, 5), np.float32), "shape [6, 3, L, L]"),
        (np.full((6, 3, 2, 2), -1.0, np.float32), "negative"),
        (np.full((6, 3, 2, 2), np.inf, np.float32), "NaN or infinite"),
    ],
)
def test_write_rejects_bad_cubemaps(tmp_path, cube, fault):
    with pytest.raises(ValueError, match="out.exr") as err:
        write_cubemap(tmp_path / "out.exr", cube)
    assert fault in str(err.value)
    assert only_files(tmp_path) == []


def test_failed_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "sky.exr"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_target(target) as tmp:
        with open(tmp, "wb") as f:
            f.write(b"half written")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"old"
    assert only_files(tmp_path) == ["sky.exr"]


def test_a_folder_at_the_target_is_named_and_kept(tmp_path):
    """Writing to a path where a folder stands fails before writing, naming the target, not the
    temporary file (os.replace would report that one)."""
    (tmp_path / "sky.exr").mkdir()
    with pytest.raises(IsADirectoryError) as err:
        write_cubemap(tmp_path / "sky.exr", np.full((6, 3, 4, 4), 0.5, np.float32))
    assert err.value.filename == str(tmp_path / "sky.exr") and "name a file" in err.value.strerror
    assert only_files(tmp_path) == ["sky.exr"] and (tmp_path / "sky.exr").is_dir()


HDR_HEADER = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n"


def test_radiance_hdr_flat_and_rle(tmp_path):
    # (128, 64, 32, e=129) is (1, 0.5, 0.25) * 2 ** (129 - 136) * 128 = (1, 0.5, 0.25); e = 0 is black
    flat = bytes([128, 64, 32, 129, 0, 0, 0, 0, 128, 64, 32, 130, 1, 2, 3, 0] * 2)
    (tmp_path / "flat.hdr").write_bytes(HDR_HEADER + b"-Y 2 +X 4\n" + flat)
    expected_row = [[1, 0.5, 0.25], [0, 0, 0], [2, 1, 0.5], [0, 0, 0]]
    np.testing.assert_array_equal(read_equirect(tmp_path / "flat.hdr"), np.array([expected_row] * 2, np.float32))
    # new RLE, width 8: per channel runs (count > 128: repeat the next byte) and literals
    row = bytes([2, 2, 0, 8])
    row += bytes([128 + 8, 128])  # R: eight times 128
    row += bytes([4, 0, 64, 128, 255, 128 + 4, 64])  # G: literal 0 64 128 255, then four 64
    row += bytes([128 + 8, 32])  # B
    row += bytes([128 + 8, 129])  # E
    (tmp_path / "rle.hdr").write_bytes(HDR_HEADER + b"-Y 4 +X 8\n" + row * 4)
    image = read_equirect(tmp_path / "rle.hdr")
    assert image.shape == (4, 8, 3) and image.dtype == np.float32
    first = image[0]
    np.testing.assert_array_equal(first[:, 0], np.ones(8))
    np.testing.assert_array_equal(first[:, 1], np.array([0, 64, 128, 255, 64, 64, 64, 64]) / 128)
    np.testing.assert_array_equal(first[:, 2], np.full(8, 0.25))
    np.testing.assert_array_equal(image, np.broadcast_to(first, (4, 8, 3)))


@pytest.mark.parametrize(
    "data, fault",
    [
        (b"P6\n", "not a Radiance HDR"),
        (HDR_HEADER + b"+Y 2 +X 4\n" + bytes(32), "resolution line"),
        (HDR_HEADER + b"-Y 2 +X 4\n" + bytes(20), "truncated at scanline 1"),
        (HDR_HEADER + b"-Y 1 +X 8\n" + bytes([2, 2, 0, 8, 128 + 9, 1]), "bad run-length"),
    ],
)
def test_bad_radiance_hdr(tmp_path, data, fault):
    (tmp_path / "bad.hdr").write_bytes(data)
    with pytest.raises(ValueError, match="bad.hdr") as err:
        read_equirect(tmp_path / "bad.hdr")
    assert fault in str(err.value)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.exr"):
        read_cubemap(tmp_path / "nowhere.exr")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="junk.png.*not a readable PNG"):
        read_cubemap(tmp_path / "junk.png")
    Image.new("L", (8, 6)).save(tmp_path / "grey.png")
    with pytest.raises(ValueError, match="grey.png.*mode L"):
        read_cubemap(tmp_path / "grey.png")
    with pytest.raises(ValueError, match="sky.jpg.*unsupported sky image format"):
        read_cubemap(tmp_path / "sky.jpg")
    with pytest.raises(ValueError, match="sky.png.*written as .exr"):
        write_cubemap(tmp_path / "sky.png", random_cube())


def test_equirect_rejects_nan_panorama():
    pano = np.zeros((8, 16, 3), np.float32)
    pano[2, 3, 0] = np.nan
    with pytest.raises(ValueError, match="panorama: 1 texel values are NaN"):
        equirect_to_cubemap(pano, 4)


def test_missing_parent_folders_are_made(tmp_path):
    target = tmp_path / "new" / "deeper" / "sky.exr"
    cube = np.full((6, 3, 4, 4), 0.5, np.float32)
    write_cubemap(target, cube)
    np.testing.assert_array_equal(read_cubemap(target), cube)
    assert only_files(target.parent) == ["sky.exr"]
