"""One training process of tests/test_train_distributed.py, started by torchrun:

    torchrun --standalone --nproc-per-node N tests/distributed_worker.py SCENE RUN CONFIG_JSON
             [--resume] [--stop-after K] [--fail-at K --fail-rank R]

trains CONFIG_JSON (a RunConfig's JSON) on SCENE into RUN through warpsky.train.driver.train.
``--stop-after K``: rank 0 gets a Ctrl-C (SIGINT) at the end of step K (the run stops there,
every process with it). ``--fail-at K``: rank R raises an error during step K.
"""

import argparse
import os
import signal
from pathlib import Path

import torch.distributed
from torch.distributed.elastic.multiprocessing.errors import record

from warpsky.config import RunConfig
from warpsky.train.driver import train
from warpsky.train.loop import Trainer


@record
def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("scene")
    p.add_argument("run")
    p.add_argument("config")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--stop-after", type=int)
    p.add_argument("--fail-at", type=int)
    p.add_argument("--fail-rank", type=int, default=1)
    args = p.parse_args()
    rank = int(os.environ.get("RANK", "0"))
    original = Trainer.train_step

    def step(self, psnr=True):
        if args.fail_at is not None and rank == args.fail_rank and self.step == args.fail_at:
            raise RuntimeError(f"a deliberate failure in step {self.step}")
        row = original(self, psnr)
        if args.stop_after is not None and rank == 0 and self.step == args.stop_after:
            os.kill(os.getpid(), signal.SIGINT)
        return row

    Trainer.train_step = step
    cfg = None if args.resume else RunConfig.from_json(Path(args.config).read_text())
    train(None if args.resume else args.scene, args.run, cfg, resume=args.resume, progress=False)
    # the run left its process group (World.close): no gloo thread outlives the interpreter
    assert not torch.distributed.is_initialized(), "train() returned with the process group still open"


if __name__ == "__main__":
    main()
