"""Rung 2: warpsky.rasterize (Warp, float32) against the float64 brute-force twin."""

import pytest
import torch

import warpsky
from warpsky import reference

from compare import assert_forward_close, assert_grads_close, render_both
from gaussian_scenes import random_scene


@pytest.mark.parametrize("sh_degree", [None, 0, 1, 2, 3])
@pytest.mark.parametrize("background", [None, "color", "image"])
@pytest.mark.parametrize("with_depth", [True, False])
def test_matches_reference(device, sh_degree, background, with_depth):
    scene = random_scene(n=40, width=37, height=29, seed=sh_degree or 0, sh_degree=sh_degree, background=background, device=device)
    out_w, out_r, g_w, g_r, _ = render_both(scene, with_depth=with_depth)
    assert_forward_close(out_w, out_r, atol=1e-4)
    assert_grads_close(g_w, g_r, rtol=1e-3)


@pytest.mark.parametrize("width,height,tile_size", [(16, 16, 16), (50, 21, 16), (33, 47, 8), (40, 30, 32), (9, 7, 1)])
def test_image_and_tile_sizes(device, width, height, tile_size):
    scene = random_scene(n=30, width=width, height=height, seed=width, device=device)
    scene.kwargs["tile_size"] = tile_size
    out_w, out_r, g_w, g_r, _ = render_both(scene)
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


def test_many_overlapping_gaussians(device):
    """Dense, opaque scene: long per-pixel lists and pixels that stop early (T <= 1e-4)."""
    scene = random_scene(n=400, width=32, height=24, seed=7, spread=0.3, scale_range=(0.1, 0.3), device=device)
    scene.opacities = torch.full_like(scene.opacities, 0.9)
    out_w, out_r, g_w, g_r, meta = render_both(scene)
    assert float(out_r[1].max()) > 0.999, "the scene should saturate some pixels"
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


def test_meta_outputs(device):
    scene = random_scene(n=25, device=device).to(torch.float32, requires_grad=True)
    rgb, alpha, meta = warpsky.rasterize(*scene.args(), absgrad=True)
    meta["means2d"].retain_grad()
    assert meta["depth"].shape == (scene.height, scene.width, 1)
    assert meta["radii"].shape == (25,) and meta["radii"].dtype == torch.int32
    assert meta["means2d"].shape == (25, 2) and meta["depths"].shape == (25,)
    (rgb.sum() + alpha.sum()).backward()
    grad2d, absgrad = meta["means2d"].grad, meta["means2d_absgrad"]
    assert grad2d.shape == (25, 2) and absgrad.shape == (25, 2)
    visible = meta["radii"] > 0
    assert 0 < int(visible.sum()) < 25, "the scene should have culled and visible Gaussians"
    assert bool((absgrad >= grad2d.abs() - 1e-6).all()), "|sum| <= sum |.|"
    assert float(grad2d[~visible].abs().sum()) == 0.0 and float(absgrad[~visible].abs().sum()) == 0.0
    assert float(absgrad[visible].sum()) > 0.0


def test_screen_space_gradient_matches_reference(device):
    """meta["means2d"].grad, the pixel-space gradient the densification statistics read
    (warpsky.strategy), equals d loss / d means2d of the float64 twin's projected means, for the
    visible Gaussians, with a cotangent on rgb and alpha (the means3d gradients above flow
    through it, but a wrong value here would change only how many Gaussians grow)."""
    scene = random_scene(n=60, width=40, height=30, seed=3, device=device)
    sw = scene.to(torch.float32, requires_grad=True)
    rgb, alpha, meta = warpsky.rasterize(*sw.args())
    meta["means2d"].retain_grad()
    g = torch.Generator().manual_seed(1)
    cot_rgb = torch.randn(scene.height, scene.width, 3, generator=g, dtype=torch.float64)
    cot_alpha = torch.randn(scene.height, scene.width, 1, generator=g, dtype=torch.float64)
    ((rgb.double().cpu() * cot_rgb).sum() + (alpha.double().cpu() * cot_alpha).sum()).backward()
    sr = scene.to(torch.float64, requires_grad=True, device="cpu")
    means, quats, scales, opacities, colors, viewmat, K, width, height = sr.args()
    means2d, conics, depths, valid = reference.project(means, quats, scales, viewmat, K, width, height)
    means2d.retain_grad()
    r_rgb, r_alpha, _ = reference.blend(means2d, conics, colors, opacities, depths, valid, width, height)
    ((r_rgb * cot_rgb).sum() + (r_alpha * cot_alpha).sum()).backward()
    visible = (meta["radii"] > 0).cpu()
    assert 40 < int(visible.sum()) <= 60, "most of the scene's Gaussians should be visible"
    torch.testing.assert_close(meta["means2d"].grad.double().cpu()[visible], means2d.grad[visible],
                               rtol=1e-4, atol=1e-5)


def test_sh_pair_equals_one_tensor(device):
    """rasterize with colors = (sh0, shN) renders what the one [N,16,3] tensor renders, bit for
    bit (the kernels read the same coefficients), and gives the same gradients, split: bit for
    bit on the CPU; on CUDA the blend backward adds each block's sums atomically in no fixed
    order, so gradients of two identical calls differ in the last bits there (up to 6e-7
    relative, measured on an H100, 2026-12-15) and are compared to float32 rounding."""
    scene = random_scene(n=40, sh_degree=3, seed=5, device=device)
    leaves = lambda: [t.detach().clone().requires_grad_() for t in (scene.means, scene.quats, scene.scales)]  # noqa: E731
    cot = torch.randn(scene.height, scene.width, 3, generator=torch.Generator().manual_seed(4)).to(device)
    results = []
    for pair in (False, True):
        means, quats, scales = leaves()
        coeffs = [scene.colors[:, :1].clone(), scene.colors[:, 1:].clone()] if pair else [scene.colors.clone()]
        coeffs = [c.requires_grad_() for c in coeffs]
        rgb, alpha, _ = warpsky.rasterize(means, quats, scales, scene.opacities, tuple(coeffs) if pair else coeffs[0],
                                          scene.viewmat, scene.K, scene.width, scene.height, sh_degree=3)
        grads = torch.autograd.grad((rgb * cot).sum() + alpha.sum(), [means, quats, scales, *coeffs])
        results.append((rgb, alpha, *grads[:3], torch.cat(grads[3:], 1)))
    exact = torch.device(device).type == "cpu"
    for k, (one, split) in enumerate(zip(*results)):
        forward = k < 2  # rgb, alpha
        tol = 0 if forward or exact else 1e-5
        torch.testing.assert_close(split, one, rtol=tol, atol=tol * 0.1)


@pytest.fixture
def cpu_blocks():
    """Run Warp CPU kernels with real blocks, so that the backward's block reduction (the CUDA
    path) is exercised on the CPU too."""
    import warp as wp

    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    yield
    wp.config.enable_cpu_blocks = old


@pytest.mark.parametrize("tile_size,n,spread,with_depth", [(16, 40, 0.7, True), (8, 400, 0.3, True), (4, 60, 0.7, True),
                                                           (24, 60, 0.7, True), (16, 40, 0.7, False), (8, 400, 0.3, False)])
def test_block_reduction_matches_reference(device, cpu_blocks, tile_size, n, spread, with_depth):
    """Both backward variants (with the depth output in the loss, and without: the kernel
    that neither reads depths nor reduces their gradient) against the reference."""
    scene = random_scene(n=n, width=37, height=29, seed=n, spread=spread, background="color", device=device)
    scene.kwargs["tile_size"] = tile_size
    out_w, out_r, g_w, g_r, _ = render_both(scene, with_depth=with_depth)
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


@pytest.mark.parametrize("opacity,with_depth", [(0.9, True), (0.02, True), (0.02, False)])
def test_block_backward_over_several_batches(device, cpu_blocks, opacity, with_depth):
    """The CUDA backward's blocks walk their tile's list together, back to front from the
    block's deepest last index: lists several times a block long, on saturated pixels (each
    starting at its own last index) and on sparse ones (every Gaussian of the list reached),
    against the reference."""
    from warpsky.ops import bin_gaussians
    from warpsky.ops.blend import BACKWARD_BLOCK_MAX

    scene = random_scene(n=500, width=24, height=20, seed=11, spread=0.3, scale_range=(0.05, 0.2), device=device)
    scene.opacities = torch.full_like(scene.opacities, opacity)
    scene.kwargs["tile_size"] = 8
    out_w, out_r, g_w, g_r, meta = render_both(scene, with_depth=with_depth)
    bins = bin_gaussians(*(meta[k].detach() for k in ("means2d", "conics")), scene.opacities.float(), meta["radii"],
                         meta["depths"].detach(), scene.width, scene.height, 8)
    lengths = bins.ranges[:, 1] - bins.ranges[:, 0]
    assert int(lengths.max()) > 3 * BACKWARD_BLOCK_MAX, "some tile's list should be several blocks long"
    if opacity > 0.5:
        assert float(out_r[1].max()) > 0.999, "some pixels should stop early"
    assert_forward_close(out_w, out_r)
    assert_grads_close(g_w, g_r)


def test_shuffle_sums_only_for_whole_warps_or_single_threads():
    """The shuffle kernel's sum and vote are over 32 lanes on CUDA (a smaller block would leave
    lanes of the mask out) and the thread's own values on the CPU, so it serves those blocks
    alone; the tests with CPU blocks (``cpu_blocks``) check the tile reduction the others take."""
    from warpsky.ops.blend import _shuffles

    cuda, cpu = torch.device("cuda", 0), torch.device("cpu")
    assert [_shuffles(cuda, b) for b in (32, 16, 8, 1, 27, 64)] == [True, False, False, False, False, False]
    assert [_shuffles(cpu, b) for b in (1, 16, 32)] == [True, False, False]


def test_cuda_blocks_never_straddle_tiles():
    from warpsky.ops.blend import _cuda_block

    for limit in (32, 256):
        for ts in range(1, 33):
            b = _cuda_block(ts * ts, limit)
            assert (ts * ts) % b == 0 and b <= limit
    assert [_cuda_block(n, 256) for n in (256, 1024, 24 * 24, 17 * 17)] == [256, 256, 192, 17]
    assert [_cuda_block(n, 32) for n in (256, 64, 16, 9 * 9)] == [32, 32, 16, 27]


@pytest.mark.parametrize("tile_size,n,spread,opacity", [(16, 600, 0.3, 0.9), (16, 800, 0.5, 0.01), (24, 800, 0.5, 0.01),
                                                        (8, 400, 0.3, 0.9)])
def test_staged_forward_equals_per_pixel_forward(device, tile_size, n, spread, opacity):
    """The CUDA forward (batches of Gaussians staged in shared memory, a block stops when all
    its pixels are done) gives the per-pixel kernel's outputs, the last-blended index that the
    backward starts from included: on saturated tiles (pixels stop early) and on sparse ones
    (lists longer than a batch that no pixel finishes). Bit for bit on the CPU (run with CPU
    blocks); on a GPU the compiler may contract the two kernels' float operations differently,
    so colours and depths there agree to float32 rounding and the last indices exactly."""
    import warp as wp

    from warpsky.kernels.blend import BlendOutputs, blend_forward, blend_forward_staged
    from warpsky.ops import bin_gaussians, project_gaussians
    from warpsky.ops.blend import FORWARD_BLOCK_MAX, _cuda_block, blend_inputs, blend_outputs
    from warpsky.ops.interop import on_stream, to_warp_struct, warp_device

    scene = random_scene(n=n, width=45, height=37, seed=n, spread=spread, device=device)
    scene.opacities = torch.full_like(scene.opacities, opacity)
    w, h = scene.width, scene.height
    means2d, conics, depths, radii, _ = project_gaussians(scene.means, scene.quats, scene.scales, scene.opacities,
                                                          scene.viewmat, scene.K, w, h)
    bins = bin_gaussians(means2d, conics, scene.opacities, radii, depths, w, h, tile_size)
    block = _cuda_block(tile_size * tile_size, FORWARD_BLOCK_MAX)
    assert int((bins.ranges[:, 1] - bins.ranges[:, 0]).max()) > block, "some tile's list should span several batches"
    shared = blend_inputs(bins, means2d, conics, scene.colors, scene.opacities, depths)
    dim = bins.num_pixels_padded
    results = []
    for staged in (False, True):
        # every pixel is written: NaN and -7 would show one that is not
        out = blend_outputs(w * h, device, lambda shape, **kw: torch.full(shape, -7 if "dtype" in kw else float("nan"), **kw))
        outputs = to_warp_struct(BlendOutputs, **out)
        old = wp.config.enable_cpu_blocks
        wp.config.enable_cpu_blocks = staged
        with on_stream(device):
            if staged:
                wp.launch_tiled(blend_forward_staged(block), dim=[dim // block], inputs=[*shared, outputs],
                                device=warp_device(device), block_dim=block)
            else:
                wp.launch(blend_forward, dim=dim, inputs=[*shared, outputs], device=warp_device(device))
        wp.config.enable_cpu_blocks = old
        results.append({k: t.cpu() for k, t in out.items()})
    plain, staged = results
    if opacity > 0.5:
        assert float(plain["t"].min()) <= 1e-3, "some pixels should stop early"
    else:
        assert float(plain["t"].min()) > 1e-4, "no pixel should stop early"
    assert int((plain["last"] == -7).sum()) == 0, "every pixel written"
    assert torch.equal(plain["last"], staged["last"]), "last-blended indices"
    assert torch.equal(plain["alpha"], 1.0 - plain["t"]), "alpha = 1 - t"
    for name in ("rgb", "depth", "t", "alpha"):
        a, b = plain[name], staged[name]
        assert not a.isnan().any(), f"{name}: every pixel written"
        if device.type == "cpu":
            assert torch.equal(a, b), name
        else:
            torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-7)
