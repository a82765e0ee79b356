"""``warpsky demo``: render the built-in scene from an orbit of cameras to PNGs."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="render the built-in demo scene to PNG files (no data needed)")
    p.add_argument("-o", "--output", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--views", type=int, default=8, help="number of orbit views")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import torch
    from tqdm import tqdm

    from warpsky import rasterize
    from warpsky.demo_scene import demo_gaussians, orbit_viewmats, sky_gradient
    from warpsky.images import contact_sheet, save_png

    dev = torch.device(args.device)
    g = {k: v.to(dev) for k, v in demo_gaussians().items()}
    w, h = args.width, args.height
    f = 0.9 * w
    K = torch.tensor([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]], device=dev)
    bg = sky_gradient(w, h).to(dev)
    out = Path(args.output)
    frames, seconds = [], 0.0
    bar = tqdm(orbit_viewmats(args.views), desc="rendering", unit="view")
    for i, vm in enumerate(bar):
        t0 = time.perf_counter()
        rgb, _, _ = rasterize(g["means"], g["quats"], g["scales"], g["opacities"], g["colors"], vm.to(dev), K, w, h, background=bg)
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        seconds += time.perf_counter() - t0
        bar.set_postfix(gaussians=g["means"].shape[0], fps=f"{(i + 1) / seconds:.1f}")
        save_png(out / f"view_{i:02d}.png", rgb)
        frames.append(rgb)
    save_png(out / "orbit.png", contact_sheet(frames, columns=4))
    print(f"wrote {len(frames)} views of {g['means'].shape[0]} Gaussians at {w}x{h} to {out}/ "
          f"(and orbit.png); {len(frames) / seconds:.1f} frames/s on {dev}")
    return 0
