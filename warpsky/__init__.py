"""warpsky: sky-aware 3D Gaussian Splatting in the wild, on NVIDIA Warp kernels.

The public renderer is :func:`warpsky.rasterize`; the command line is ``warpsky`` (see
``warpsky --help``).
"""

from .render import rasterize

__version__ = "0.1.0"
__all__ = ["rasterize"]
