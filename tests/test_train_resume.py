"""Checkpoints: Ctrl-C + --resume continues exactly, and a failed write keeps the old file."""

import json
import os
import signal

import pytest
import torch

from interrupt import interrupt_at

from warpsky import run_folder as ckpt
from warpsky.config import preset
from warpsky.train.driver import train
from warpsky.train.loop import Trainer

N, M = 25, 25


def _config():
    """Fast preset at 32 px with a refine (clone/split/prune) on each side of the interruption."""
    return preset("fast").replace(iterations=N + M, max_side=32, refine_start=10, refine_every=10, refine_stop=45,
                                  grow_grad2d=0.0005, log_every=5)


def test_ctrl_c_then_resume_equals_uninterrupted_run(synth_scene, tmp_path, monkeypatch):
    straight, _ = train(synth_scene, tmp_path / "straight", _config(), progress=False)

    interrupt_at(monkeypatch, N)
    first, interrupted = train(synth_scene, tmp_path / "resumed", _config(), progress=False)
    assert interrupted and first.step == N
    monkeypatch.undo()
    with open(tmp_path / "resumed" / "metrics.jsonl", "a") as f:  # as if killed after the checkpoint, mid-line
        f.write(json.dumps({"step": N + 5, "total": 1.0}) + "\n" + '{"step": 3')
    resumed, interrupted = train(None, tmp_path / "resumed", resume=True, progress=False)
    assert not interrupted and resumed.step == N + M

    a, b = straight.state_dict(), resumed.state_dict()
    assert a["model"]["params"]["means"].shape[0] != straight.scene.points.shape[0]  # density control ran
    assert a["model"]["params"].keys() == b["model"]["params"].keys()
    for k in a["model"]["params"]:
        torch.testing.assert_close(b["model"]["params"][k], a["model"]["params"][k], rtol=1e-5, atol=1e-6, msg=k)
    for k in a["optimizers"]:
        sa, sb = a["optimizers"][k]["state"][0], b["optimizers"][k]["state"][0]
        torch.testing.assert_close(sb["exp_avg_sq"], sa["exp_avg_sq"], rtol=1e-4, atol=1e-10, msg=k)
        assert float(sa["step"]) == float(sb["step"])
    for k, v in a["model"]["networks"].items():
        torch.testing.assert_close(b["model"]["networks"][k], v, rtol=1e-5, atol=1e-6, msg=k)
    assert (a["model"]["sh_degree"], a["model"]["near_plane"]) == (b["model"]["sh_degree"], b["model"]["near_plane"])
    torch.testing.assert_close(b["strategy"]["grad2d"], a["strategy"]["grad2d"], rtol=1e-4, atol=1e-7)
    assert a["draws"] == b["draws"] == N + M and torch.equal(a["rng"]["device"], b["rng"]["device"])
    # the metrics log of the resumed run continues where the checkpoint stopped: the rows logged
    # after it, and the cut line, are gone
    rows = (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["step"] for r in rows] == list(range(5, N + M + 1, 5))



def test_sigterm_stops_after_the_step_with_a_checkpoint(synth_scene, tmp_path, monkeypatch):
    """A SIGTERM (kill, a batch scheduler's stop) is a Ctrl-C for a single process: the step ends,
    the checkpoint holds it, and SIGTERM's handler is the one from before the run."""
    before = signal.getsignal(signal.SIGTERM)
    interrupt_at(monkeypatch, 3, signal.SIGTERM)
    trainer, stopped = train(synth_scene, tmp_path / "run", preset("fast").replace(iterations=8, max_side=32),
                             progress=False)
    assert stopped and trainer.step == 3
    assert ckpt.load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")["step"] == 3
    assert signal.getsignal(signal.SIGTERM) is before

def test_failed_checkpoint_write_keeps_the_previous_one(synth_scene, tmp_path, monkeypatch):
    trainer, _ = train(synth_scene, tmp_path / "run", preset("fast").replace(iterations=2, max_side=32), progress=False)
    path = tmp_path / "run" / "checkpoints" / "last.pt"
    before = path.read_bytes()
    trainer.train_step()

    def broken_save(obj, f, *args, **kwargs):
        with open(f, "wb") as out:
            out.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(path, trainer.state_dict(), trainer.cfg)
    assert path.read_bytes() == before
    assert os.listdir(path.parent) == ["last.pt"]  # no temporary file left behind
    monkeypatch.undo()
    assert ckpt.load_checkpoint(path, trainer.cfg)["step"] == 2


def test_checkpoint_from_another_kind_of_device_loads(synth_scene, tmp_path):
    """A CUDA run's checkpoint opened on the CPU (``warpsky eval`` of a GPU run): the CUDA
    generator's 16-byte state cannot drive a CPU generator, so the ray-jitter stream restarts
    from the seed and step; everything else is restored as saved."""
    trainer, _ = train(synth_scene, tmp_path / "run", _config().replace(iterations=5), progress=False)
    state = trainer.state_dict()
    state["rng"]["device"] = torch.zeros(16, dtype=torch.uint8)  # the size of a CUDA generator's state
    other = Trainer(trainer.scene, trainer.cfg, "cpu")
    other.load_state_dict(state)
    assert other.step == 5
    torch.testing.assert_close(other.model.params["means"], trainer.model.params["means"], rtol=0, atol=0)
    expected = torch.Generator().manual_seed(trainer.cfg.train.seed + 1 + 5).get_state()
    assert torch.equal(other.generator.get_state(), expected)
