"""Shared fixtures: every kernel test runs on "cpu" and, when present, on "cuda:0"."""

import pytest
import torch
import warp as wp

# Report warnings only: no banner, no per-module load timings.
wp.config.log_level = wp.LOG_WARNING
wp.init()

# "cpu" needs Warp's CPU compiler, which the CUDA-only build on the GPU machine leaves out.
DEVICES = (["cpu"] if wp.is_cpu_available() else []) + (
    ["cuda:0"] if torch.cuda.is_available() and wp.get_cuda_device_count() > 0 else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)
