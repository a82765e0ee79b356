"""Shared fixtures: every kernel test runs on "cpu" and, when present, on "cuda:0"."""

import sys
from pathlib import Path

# The repository root must not be on sys.path (``python -m pytest`` puts the working directory
# there): its kernels/ folder (installed as warpsky.kernels) would then shadow the PyPI package
# ``kernels`` that transformers >= 5.27 depends on and imports.
_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _ROOT]

import pytest  # noqa: E402
import torch  # noqa: E402
import warp as wp  # noqa: E402

# Report warnings only: no banner, no per-module load timings.
wp.config.log_level = wp.LOG_WARNING
wp.init()

# "cpu" needs Warp's CPU compiler, which the CUDA-only build on the GPU machine leaves out.
DEVICES = (["cpu"] if wp.is_cpu_available() else []) + (
    ["cuda:0"] if torch.cuda.is_available() and wp.get_cuda_device_count() > 0 else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)
