"""warpsky: sky-aware 3D Gaussian Splatting in the wild, on NVIDIA Warp kernels.

The public renderer is :func:`warpsky.rasterize`; the command line is ``warpsky`` (see
``warpsky --help``, or ``python -m warpsky``). ``import warpsky`` itself imports neither torch
nor Warp: :func:`rasterize` is imported from :mod:`warpsky.render` on first use.
"""

__version__ = "0.1.0"
__all__ = ["rasterize"]


def _check_kernels() -> None:
    """ImportError naming the cause when this is the source folder of a checkout imported in place
    of the installed package (``python -m warpsky`` run in the checkout's root puts the root first
    on sys.path): the build maps the checkout's kernels/ to warpsky.kernels, the source folder
    has no such subpackage, and without this check the first kernel import fails far from here."""
    import importlib.util
    from pathlib import Path

    if importlib.util.find_spec(f"{__name__}.kernels") is None:
        here = Path(__file__).resolve().parent
        raise ImportError(
            f"warpsky was imported from {here}, a source folder without warpsky.kernels (the installed "
            f"package maps {here.parent / 'kernels'} there); run the installed `warpsky` command, or "
            "python -m warpsky from another folder, or install the checkout editable (pip install -e .)")


_check_kernels()


def __getattr__(name: str):
    """``warpsky.rasterize``, imported on first use (module attribute, PEP 562)."""
    if name == "rasterize":
        from .render import rasterize

        return rasterize
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
