"""Standard 3DGS PLY: round trips, the graphdeco property layout, and malformed files."""

import numpy as np
import pytest

from warpsky.ply import OPACITY_EPS, property_names, read_ply, read_ply_vertices, write_ply


def gaussians(n, degree, seed=0):
    rng = np.random.default_rng(seed)
    k = (degree + 1) ** 2
    return dict(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        quats=rng.normal(size=(n, 4)).astype(np.float32),
        scales=rng.uniform(1e-3, 2.0, size=(n, 3)).astype(np.float32),
        opacities=rng.uniform(0.01, 0.99, size=n).astype(np.float32),
        sh=rng.normal(size=(n, k, 3)).astype(np.float32),
    )


@pytest.mark.parametrize("n", [0, 7])
@pytest.mark.parametrize("degree", [0, 3])
def test_round_trip(tmp_path, n, degree):
    g = gaussians(n, degree)
    path = tmp_path / "point_cloud.ply"
    write_ply(path, **g)
    back = read_ply(path)
    assert sorted(back) == sorted(g)
    for key in ("means", "quats", "sh"):  # stored as given: bit-exact
        assert back[key].dtype == np.float32
        np.testing.assert_array_equal(back[key], g[key])
    raw = read_ply_vertices(path)
    assert list(raw.dtype.names) == property_names((degree + 1) ** 2)
    assert raw.dtype == np.dtype([(name, "<f4") for name in raw.dtype.names])
    # log / logit are what is stored, bit-exact to their float32 rounding
    log_s = np.log(g["scales"].astype(np.float64)).astype(np.float32)
    np.testing.assert_array_equal(np.stack([raw[f"scale_{i}"] for i in range(3)], axis=-1).reshape(n, 3), log_s)
    o = g["opacities"].astype(np.float64)
    np.testing.assert_array_equal(raw["opacity"], np.log(o / (1 - o)).astype(np.float32))
    np.testing.assert_array_equal(np.stack([raw[c] for c in ("nx", "ny", "nz")]), np.zeros((3, n), np.float32))
    # decoding exp / sigmoid costs one float32 rounding of the stored value plus one of the result
    rtol = 2.0**-23 * (1.0 + np.abs(log_s.astype(np.float64)))
    assert np.all(np.abs(back["scales"] / g["scales"] - 1.0) <= rtol)
    assert np.all(np.abs(back["opacities"] - g["opacities"]) <= 2.0**-22)


def test_sh_rest_is_channel_major(tmp_path):
    g = gaussians(2, 3)
    k = np.arange(16)[None, :, None]
    c = np.arange(3)[None, None, :]
    g["sh"] = np.broadcast_to(100.0 * c + k, (2, 16, 3)).astype(np.float32)
    write_ply(tmp_path / "g.ply", **g)
    raw = read_ply_vertices(tmp_path / "g.ply")
    np.testing.assert_array_equal(raw["f_dc_0"], [0, 0])
    np.testing.assert_array_equal(raw["f_dc_2"], [200, 200])
    # f_rest_{c * 15 + k - 1} is coefficient k of channel c
    assert raw["f_rest_0"][0] == 1 and raw["f_rest_14"][0] == 15
    assert raw["f_rest_15"][0] == 101 and raw["f_rest_44"][0] == 215


def test_opacity_zero_and_one_stay_finite(tmp_path):
    g = gaussians(2, 0)
    g["opacities"] = np.array([0.0, 1.0], np.float32)
    write_ply(tmp_path / "g.ply", **g)
    raw = read_ply_vertices(tmp_path / "g.ply")
    assert np.isfinite(raw["opacity"]).all()
    back = read_ply(tmp_path / "g.ply")["opacities"]
    assert 0 < back[0] and back[1] < 1
    assert back[1] == np.float32(1 - OPACITY_EPS)
    # the float32 logit of OPACITY_EPS is rounded, which moves the decoded value by an ulp or so
    np.testing.assert_allclose(back[0], OPACITY_EPS, rtol=2.0**-22)


def write_raw(path, header_lines, payload):
    path.write_bytes(("\n".join(header_lines) + "\n").encode("ascii") + payload)
    return path


def standard_header(n, names, fmt="binary_little_endian"):
    return ["ply", f"format {fmt} 1.0", f"element vertex {n}"] + [f"property float {p}" for p in names] + ["end_header"]


@pytest.mark.parametrize(
    "case, fault",
    [
        ("missing_rot", "missing PLY properties rot_3"),
        ("rest_count", "not a multiple of 3"),
        ("rest_not_square", "not (degree + 1)^2"),
        ("truncated", "truncated"),
        ("trailing", "trailing bytes"),
        ("ascii", "ascii"),
        ("big_endian", "binary_big_endian"),
        ("not_ply", "not a PLY file"),
        ("no_end", "no 'end_header'"),
        ("face_element", "unsupported PLY element"),
        ("list_property", "unsupported PLY property"),
    ],
)
def test_malformed_files(tmp_path, case, fault):
    names = property_names(1)
    n = 3
    payload = np.zeros((n, len(names)), "<f4").tobytes()
    header = standard_header(n, names)
    if case == "missing_rot":
        header, payload = standard_header(n, names[:-1]), payload[: n * 4 * (len(names) - 1)]
    elif case == "rest_count":
        extra = names + ["f_rest_0", "f_rest_1"]
        header, payload = standard_header(n, extra), np.zeros((n, len(extra)), "<f4").tobytes()
    elif case == "rest_not_square":
        extra = property_names(4)[:-1] + ["f_rest_9", "f_rest_10", "f_rest_11"]
        header, payload = standard_header(n, extra), np.zeros((n, len(extra)), "<f4").tobytes()
    elif case == "truncated":
        payload = payload[:-5]
    elif case == "trailing":
        payload = payload + b"\0"
    elif case == "ascii":
        header, payload = standard_header(n, names, "ascii"), b"0 " * len(names) * n
    elif case == "big_endian":
        header = standard_header(n, names, "binary_big_endian")
    elif case == "not_ply":
        header = ["plx"] + header[1:]
    elif case == "no_end":
        header = header[:-1]
    elif case == "face_element":
        header = header[:-1] + ["element face 0", "property list uchar int vertex_indices", "end_header"]
    elif case == "list_property":
        header = header[:-1] + ["property list uchar int extra", "end_header"]
    path = write_raw(tmp_path / f"bad_{case}.ply", header, payload)
    with pytest.raises(ValueError, match=f"bad_{case}.ply") as err:
        read_ply(path)
    assert fault in str(err.value)


@pytest.mark.parametrize(
    "change, fault",
    [
        (dict(quats=np.zeros((2, 3), np.float32)), "quats must have shape [3, 4] (N=3), got [2, 3]"),
        (dict(sh=np.zeros((3, 2, 3), np.float32)), "not (degree + 1)^2"),
        (dict(scales=-np.ones((3, 3), np.float32)), "scales must be positive"),
        (dict(opacities=np.array([0.5, 1.5, 0.5], np.float32)), "opacities must lie in [0, 1]"),
        (dict(means=np.full((3, 3), np.nan, np.float32)), "means holds NaN"),
    ],
)
def test_write_rejects_bad_arrays(tmp_path, change, fault):
    g = gaussians(3, 0) | change
    with pytest.raises(ValueError, match="out.ply") as err:
        write_ply(tmp_path / "out.ply", **g)
    assert fault in str(err.value)
    assert list(tmp_path.iterdir()) == []
