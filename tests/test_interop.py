"""The torch -> Warp struct boundary (warpsky.ops.interop.to_warp_struct): fields by name, with
the struct's own dtypes, clear errors, and tensors kept alive for as long as the struct."""

import gc

import pytest
import torch
import warp as wp

from warpsky.kernels.tiles import ScreenGaussians, TileGrid, TileLists
from warpsky.ops.interop import to_warp_struct, warp_device


@wp.kernel
def _read_back(gaussians: ScreenGaussians, lists: TileLists, out: wp.array2d(dtype=float)):
    """out[i] = (means2d, conics, opacity, gauss_ids[i], the grid's five numbers) of element i."""
    i = wp.tid()
    m = gaussians.means2d[i]
    c = gaussians.conics[i]
    g = lists.grid
    out[i, 0] = m[0]
    out[i, 1] = m[1]
    out[i, 2] = c[0]
    out[i, 3] = c[1]
    out[i, 4] = c[2]
    out[i, 5] = gaussians.opacities[i]
    out[i, 6] = float(lists.gauss_ids[i])
    out[i, 7] = float(g.width)
    out[i, 8] = float(g.height)
    out[i, 9] = float(g.tile_size)
    out[i, 10] = float(g.tiles_x)
    out[i, 11] = float(g.tiles_y)


def _structs(n: int, device, means2d=None):
    means2d = torch.arange(2 * n, dtype=torch.float32, device=device).reshape(n, 2) if means2d is None else means2d
    conics = torch.arange(3 * n, dtype=torch.float32, device=device).reshape(n, 3) + 0.5
    gaussians = to_warp_struct(ScreenGaussians, means2d=means2d, conics=conics, opacities=conics[:, 0] / 1000)
    grid = to_warp_struct(TileGrid, width=37, height=29, tile_size=16, tiles_x=3, tiles_y=2)
    lists = to_warp_struct(TileLists, grid=grid, ranges=torch.zeros(6, 2, dtype=torch.int32, device=device),
                           gauss_ids=torch.arange(n, dtype=torch.int32, device=device) * 7)
    return gaussians, lists, means2d, conics


def _launch(gaussians, lists, n, device):
    out = torch.zeros(n, 12, device=device)
    wp.launch(_read_back, dim=n, inputs=[gaussians, lists, wp.from_torch(out)], device=warp_device(device))
    return out


def test_fields_reach_the_kernel(device):
    n = 50
    gaussians, lists, means2d, conics = _structs(n, device)
    out = _launch(gaussians, lists, n, device)
    torch.testing.assert_close(out[:, 0:2], means2d, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 2:5], conics, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 5], conics[:, 0] / 1000, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 6], torch.arange(n, device=device).float() * 7, rtol=0, atol=0)
    assert out[:, 7:].cpu().unique(dim=0).tolist() == [[37.0, 29.0, 16.0, 3.0, 2.0]]


def test_struct_keeps_its_tensors_alive(device):
    """The struct alone must keep what it views alive until the launch, even when every other
    reference is gone and the freed memory would be reused: here a temporary (the opacities)
    and the copy made to view a strided means2d."""
    n = 100_000
    wide = torch.arange(4 * n, dtype=torch.float32, device=device).reshape(n, 4)
    gaussians, lists, _, conics = _structs(n, device, means2d=wide[:, ::2])
    want_means, want_opac = wide[:, ::2].clone(), conics[:, 0].clone() / 1000
    del wide, conics
    gc.collect()
    junk = [torch.full((n, 2), -1.0, device=device) for _ in range(8)]  # would take freed blocks
    out = _launch(gaussians, lists, n, device)
    del junk
    torch.testing.assert_close(out[:, 0:2], want_means, rtol=0, atol=0)
    torch.testing.assert_close(out[:, 5], want_opac, rtol=0, atol=0)


def test_bad_fields_are_named():
    m2, cn, op = torch.zeros(4, 2), torch.zeros(4, 3), torch.zeros(4)
    with pytest.raises(TypeError, match=r"ScreenGaussians: missing fields \['opacities'\], unknown fields \['opacity'\]"):
        to_warp_struct(ScreenGaussians, means2d=m2, conics=cn, opacity=op)
    with pytest.raises(ValueError, match=r"ScreenGaussians.opacities: expected a tensor of 1 dimension"):
        to_warp_struct(ScreenGaussians, means2d=m2, conics=cn, opacities=torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"ScreenGaussians.conics: cannot view a tensor of shape \(4, 2\) as Warp "
                                         r"vec3f: its last dimension\(s\) must be \(3,\)"):
        to_warp_struct(ScreenGaussians, means2d=m2, conics=torch.zeros(4, 2), opacities=op)
    with pytest.raises(TypeError, match=r"ScreenGaussians.opacities: cannot view a torch.int32 tensor as Warp float32: "
                                        r"it needs torch.float32"):
        to_warp_struct(ScreenGaussians, means2d=m2, conics=cn, opacities=torch.zeros(4, dtype=torch.int32))


@wp.kernel
def _double(src: wp.array(dtype=wp.vec2), dst: wp.array(dtype=wp.vec2)):
    i = wp.tid()
    dst[i] = 2.0 * src[i]


def test_strided_views_are_not_copied(device):
    """``to_warp(..., strided=True)`` and ``Strided`` pass a column slice with its strides: the
    kernel reads the slice's elements and its writes land in the viewed tensor itself; a
    broadcast (stride 0) or a non-contiguous component dimension is copied instead."""
    from warpsky.ops.interop import Strided, to_warp

    packed = torch.arange(5 * 9, dtype=torch.float32, device=device).reshape(5, 9)
    dst = torch.zeros(5, 9, device=device)
    wp.launch(_double, dim=5, inputs=[to_warp(packed[:, 3:5], wp.vec2, strided=True),
                                      to_warp(dst[:, 3:5], wp.vec2, strided=True)], device=warp_device(device))
    torch.testing.assert_close(dst[:, 3:5], 2 * packed[:, 3:5], rtol=0, atol=0)
    assert float(dst[:, :3].abs().max()) == 0.0 and float(dst[:, 5:].abs().max()) == 0.0
    view = to_warp(packed[:, 3:5], wp.vec2, strided=True)
    assert view.data == packed[:, 3:5].data_ptr() and tuple(view.strides)[:1] == (36,)
    assert to_warp(packed[:, 3:5], wp.vec2).data != packed[:, 3:5].data_ptr()  # the default copies
    broadcast = torch.ones(1, 2, device=device).expand(5, 2)
    assert tuple(to_warp(broadcast, wp.vec2, strided=True).strides)[:1] == (8,)
    every_other = packed[:, 0:4:2]  # components 8 bytes apart: Warp cannot view it as vec2
    assert to_warp(every_other, wp.vec2, strided=True).data != every_other.data_ptr()
    means2d = to_warp_struct(ScreenGaussians, means2d=Strided(packed[:, 3:5]), conics=packed[:, :3],
                             opacities=packed[:, 8]).means2d
    assert means2d.data == packed[:, 3:5].data_ptr()


@pytest.mark.parametrize("shape, dtype, index", [
    ((7,), None, None), ((7,), wp.int32, None), ((5, 3), wp.vec3, None), ((5, 4), wp.vec4, None),
    ((1, 4, 4), wp.mat44, None), ((1, 3, 3), wp.mat33, None), ((6, 3, 8, 8), None, None), ((3,), wp.vec3, None),
    ((5, 9), wp.vec2, (slice(None), slice(3, 5))), ((4, 2, 6), None, (slice(None), 1)),
])
def test_descriptors_equal_warps_own(device, shape, dtype, index):
    """``to_warp`` builds Warp's array descriptor itself (faster than ``wp.from_torch``): field
    for field it is the one Warp makes, for contiguous tensors, strided views, one vector and the
    matrices of the camera."""
    from warpsky.ops.interop import to_warp

    torch_dtype = torch.int32 if dtype is wp.int32 else torch.float32
    t = torch.arange(int(torch.tensor(shape).prod()), device=device).to(torch_dtype).reshape(shape)
    if index is not None:
        t = t[index]
    ours = to_warp(t, dtype, strided=True)
    theirs = wp.from_torch(t, dtype=dtype, return_ctype=True)
    fields = lambda d: (d.data, d.grad, d.ndim, d.flags, tuple(d.shape), tuple(d.strides))  # noqa: E731
    assert fields(ours) == fields(theirs)


@pytest.mark.skipif(not torch.cuda.is_available() or wp.get_cuda_device_count() == 0, reason="needs a CUDA device")
def test_warp_launches_follow_torchs_current_cuda_stream():
    """on_stream leaves Warp's stream on torch's current one (so the next call costs a lookup),
    follows torch onto a side stream and back, and a kernel launched under the side stream sees
    the values torch's ops queued there before it."""
    from warpsky.ops.interop import on_stream
    from warpsky.ops.cubemap import padded_rings
    from warpsky.ops.tv import cube_tv, ring_tv_torch

    dev = torch.device("cuda", 0)
    wdev = warp_device(dev)
    with on_stream(dev):
        pass
    assert wdev.stream.cuda_stream == torch.cuda.current_stream(dev).cuda_stream  # left there on exit
    side = torch.cuda.Stream(dev)
    side.wait_stream(torch.cuda.current_stream(dev))
    with torch.cuda.stream(side):
        a = torch.randn(2048, 2048, device=dev)
        cube = (a @ a).view(-1)[: 6 * 3 * 16 * 16].view(6, 3, 16, 16) * 1e-3  # queued behind a matmul
        got = cube_tv(cube)
        assert wdev.stream.cuda_stream == side.cuda_stream
        expected = ring_tv_torch(padded_rings(cube.double()).reshape(-1, 18, 18))
    torch.cuda.current_stream(dev).wait_stream(side)
    with on_stream(dev):
        assert wdev.stream.cuda_stream == torch.cuda.current_stream(dev).cuda_stream
    torch.testing.assert_close(got.double(), expected, rtol=1e-5, atol=0)
