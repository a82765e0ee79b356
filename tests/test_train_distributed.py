"""Data-parallel training over processes (torch.distributed, gloo on the CPU), started by torchrun
as a user would: 2 processes with a batch of 2 equal 1 process with a batch of 2, a run resumes
with another process count, and a failing process stops the whole run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from interrupt import interrupt_at

from warpsky.config import preset
from warpsky.run_folder import load_checkpoint
from warpsky.train.driver import train

WORKER = Path(__file__).with_name("distributed_worker.py")
STEPS, HALF = 16, 8
#: seconds any torchrun call may take before the test fails (no hang)
TIMEOUT = 240


def _config():
    """Fast preset at 24 px, 2 photos a step, refines at steps 5, 10 and 15 (one on each side of HALF)."""
    return preset("fast").replace(iterations=STEPS, max_side=24, batch_size=2, refine_start=4, refine_every=5,
                                  refine_stop=16, grow_grad2d=0.0005, log_every=4)


def _torchrun(tmp_path, *args, processes=2):
    config = tmp_path / "config.json"
    config.write_text(_config().to_json())
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}",
           str(WORKER), *map(str, args[:2]), str(config), *map(str, args[2:])]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, env=env)


@pytest.fixture
def one_thread():
    """torch on one thread, as in each torchrun process (OMP_NUM_THREADS=1): CPU reductions and
    convolutions add in another order on more threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def one_process(synth_scene, tmp_path_factory):
    """The reference: STEPS steps with a batch of 2 in this one process (on one thread)."""
    run = tmp_path_factory.mktemp("one") / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trainer, _ = train(synth_scene, run, _config(), progress=False)
    finally:
        torch.set_num_threads(threads)
    return trainer.state_dict(), run


def _assert_same_training(state: dict, expected: dict) -> None:
    assert state["step"] == expected["step"]
    a, b = expected["model"], state["model"]
    assert a["params"]["means"].shape[0] != 500  # the density control ran
    for k in a["params"]:
        torch.testing.assert_close(b["params"][k], a["params"][k], rtol=1e-5, atol=1e-6, msg=k)
    for k, v in a["networks"].items():
        torch.testing.assert_close(b["networks"][k], v, rtol=1e-5, atol=1e-6, msg=k)
    for k in expected["optimizers"]:
        sa, sb = expected["optimizers"][k]["state"][0], state["optimizers"][k]["state"][0]
        torch.testing.assert_close(sb["exp_avg_sq"], sa["exp_avg_sq"], rtol=1e-4, atol=1e-12, msg=k)
    torch.testing.assert_close(state["strategy"]["grad2d"], expected["strategy"]["grad2d"], rtol=1e-4, atol=1e-7)
    assert torch.equal(state["strategy"]["count"], expected["strategy"]["count"])
    assert state["draws"] == expected["draws"]
    assert torch.equal(state["rng"]["device"], expected["rng"]["device"])


def _rows(run: Path) -> list[dict]:
    rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "train_seconds"} for r in rows]


def test_two_processes_equal_one_with_the_same_batch(synth_scene, one_process, tmp_path):
    expected, reference_run = one_process
    done = _torchrun(tmp_path, synth_scene, tmp_path / "run")
    assert done.returncode == 0, done.stderr[-3000:]
    _assert_same_training(load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt"), expected)
    # rank 0 alone wrote the metrics: one row every log_every steps, the batch's means
    rows, reference = _rows(tmp_path / "run"), _rows(reference_run)
    assert [r["step"] for r in rows] == [r["step"] for r in reference] == list(range(4, STEPS + 1, 4))
    for r, e in zip(rows, reference):
        assert r.keys() == e.keys() and r["gaussians"] == e["gaussians"]
        assert r["total"] == pytest.approx(e["total"], rel=1e-5) and r["psnr"] == pytest.approx(e["psnr"], rel=1e-5)


def test_a_two_process_run_resumes_in_one(synth_scene, one_process, tmp_path, one_thread):
    """2 processes stopped by a Ctrl-C on rank 0 after step HALF (both stop there), then the
    rest in this one process: the same run as one process throughout."""
    expected, _ = one_process
    run = tmp_path / "run"
    done = _torchrun(tmp_path, synth_scene, run, "--stop-after", HALF)
    assert done.returncode == 0, done.stderr[-3000:]
    assert load_checkpoint(run / "checkpoints" / "last.pt")["step"] == HALF
    resumed, interrupted = train(None, run, resume=True, progress=False)
    assert not interrupted
    _assert_same_training(resumed.state_dict(), expected)


def test_a_one_process_run_resumes_in_two(synth_scene, one_process, tmp_path, one_thread, monkeypatch):
    """This one process stopped by a Ctrl-C after step HALF, then the rest in 2 processes."""
    expected, _ = one_process
    interrupt_at(monkeypatch, HALF)
    run = tmp_path / "run"
    first, interrupted = train(synth_scene, run, _config(), progress=False)
    assert interrupted and first.step == HALF
    done = _torchrun(tmp_path, synth_scene, run, "--resume")
    assert done.returncode == 0, done.stderr[-3000:]
    _assert_same_training(load_checkpoint(run / "checkpoints" / "last.pt"), expected)


def test_a_failing_process_stops_the_run(synth_scene, tmp_path):
    done = _torchrun(tmp_path, synth_scene, tmp_path / "run", "--fail-at", 3, "--fail-rank", 1)
    assert done.returncode != 0
    assert "a deliberate failure in step 3" in done.stderr
    assert "in training process 1 of 2" in done.stderr
    assert not (tmp_path / "run" / "checkpoints" / "last.pt").exists()  # rank 0 did not finish either
