"""tools/bench_train.py's probe of gsplat's opacity reset (gsplat 1.5.3's DefaultStrategy never
runs it; the benchmark's gsplat loop then applies it), its report of a call where a run
failed, and its host profile's callers."""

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


def _row(run: str, its: float) -> dict:
    return {"run": run, "steps": 10, "seconds": 10 / its, "its": its, "densify_ms": 0.5, "peak": float("nan"),
            "gaussians": 1234, "scores": None, "stages": {"loss": 1.25, "other": 0.5, "step": 4.0}}


def test_a_failed_run_leaves_the_others_and_is_reported():
    """A run that raises a RuntimeError gives its message in place of a row, the runs after it
    still run, and the report lists it under the table; other errors still stop the call."""
    ran = []

    def run_one(kind):
        ran.append(kind)
        if kind == "method":
            raise RuntimeError("params, grads, exp_avgs, and exp_avg_sqs must have same dtype, device, and layout")
        return _row(f"warpsky {kind}", {"baseline": 100.0, "method-eager": 40.0}[kind])

    rows, failures = bench_train.run_each(["baseline", "method", "method-eager"], run_one)
    assert ran == ["baseline", "method", "method-eager"]
    assert [r["run"] for r in rows] == ["warpsky baseline", "warpsky method-eager"]
    assert failures == {"method": "RuntimeError: params, grads, exp_avgs, and exp_avg_sqs must have same dtype, "
                                  "device, and layout"}
    text = bench_train.report(rows, "a machine", failures)
    assert "| warpsky baseline | 10 | 0.1 | 100.0 | 0.50 | - | 1,234 | - | - |" in text
    assert "| loss | 1.25 | 1.25 |" in text
    assert text.endswith("Failed runs (no figures):\n\n- method: RuntimeError: params, grads, exp_avgs, and "
                         "exp_avg_sqs must have same dtype, device, and layout\n")
    assert "Failed runs" not in bench_train.report(rows, "a machine")

    def broken(kind):
        raise KeyError(kind)

    with pytest.raises(KeyError):
        bench_train.run_each(["baseline"], broken)


def _hot_inner(n: int) -> int:
    return sum(i * i for i in range(n))


def _hot_outer() -> int:
    return _hot_inner(20_000)


def test_host_profile_names_who_calls_the_functions_with_most_own_time():
    """The cProfile part of --host-profile on the CPU: the own-time table, then the callers of
    its first entries (here _hot_inner's generator, called by ``sum``, called by _hot_inner)."""
    import torch

    text = bench_train.host_profile(_hot_outer, 3, torch.device("cpu"), top=5, callers=2)
    assert "Ordered by: internal time" in text and "was called by" in text
    callers = text[text.index("was called by"):]
    assert "_hot_inner" in callers and "<genexpr>" in callers
    assert "builtins.sum" in callers
    assert text.index("List reduced from") < text.index("was called by")  # after the own-time table
