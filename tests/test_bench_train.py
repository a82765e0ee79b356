"""tools/bench_train.py's probe of gsplat's opacity reset (gsplat 1.5.3's DefaultStrategy never
runs it; the benchmark's gsplat loop then applies it)."""

import importlib.util
import math
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "tools" / "bench_train.py"
_spec = importlib.util.spec_from_file_location("bench_train", _PATH)
bench_train = importlib.util.module_from_spec(_spec)
sys.modules["bench_train"] = bench_train
_spec.loader.exec_module(bench_train)


class _Strategy:
    """gsplat's DefaultStrategy interface, reduced to the periodic reset (to 2 x prune_opa on the
    steps that are multiples of reset_every, before refine_stop_iter) or to none."""

    resets = True

    def __init__(self, verbose, refine_start_iter, refine_stop_iter, refine_every, reset_every, prune_opa=0.005):
        self.refine_stop_iter, self.reset_every, self.prune_opa = refine_stop_iter, reset_every, prune_opa

    def initialize_state(self, scene_scale):
        return {"grad2d": None, "count": None, "scene_scale": scene_scale}

    def step_post_backward(self, params, optimizers, state, step, info, packed=False):
        assert info["means2d"].grad is not None and info["radii"].shape == (1, 1, 2)
        if self.resets and 0 < step < self.refine_stop_iter and step % self.reset_every == 0:
            cap = math.log(2 * self.prune_opa / (1 - 2 * self.prune_opa))
            params["opacities"].data.clamp_(max=cap)


class _Skipping(_Strategy):
    resets = False


def test_probe_tells_a_strategy_that_resets_from_one_that_skips():
    assert bench_train.gsplat_resets_opacities(_Strategy) is True
    assert bench_train.gsplat_resets_opacities(_Skipping) is False


def test_gsplat_153_skips_its_reset():
    """Where gsplat 1.5.3 is installed (the version of docs/benchmarks.md): its DefaultStrategy
    skips the reset, its condition being a chained comparison that ends in 0 > 0."""
    gsplat = pytest.importorskip("gsplat", reason="gsplat is not installed (it is not a warpsky dependency)")
    if gsplat.__version__ != "1.5.3":
        pytest.skip(f"gsplat {gsplat.__version__}: only 1.5.3's reset was read; the benchmark probes others")
    from gsplat.strategy import DefaultStrategy

    assert bench_train.gsplat_resets_opacities(DefaultStrategy) is False
