"""A Ctrl-C (or another signal) at a chosen training step, for the resume tests."""

import os
import signal

from warpsky.train.loop import Trainer


def interrupt_at(monkeypatch, step: int, sig: int = signal.SIGINT) -> None:
    """Send ``sig`` (default SIGINT, Ctrl-C) to this process at the end of training step ``step``."""
    original = Trainer.train_step

    def step_then_interrupt(self, psnr=True):
        row = original(self, psnr)
        if self.step == step:
            os.kill(os.getpid(), sig)
        return row

    monkeypatch.setattr(Trainer, "train_step", step_then_interrupt)
