"""Warp kernels of warpsky, installed as ``warpsky.kernels``.

Only Warp lives here (``@wp.func``, ``@wp.kernel`` and thin launch helpers); torch meets these
kernels in ``warpsky.ops`` alone.
"""
