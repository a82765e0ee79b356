"""Training: Gaussians from sparse points, the training loop, checkpoints and run folders.

``warpsky.train.driver.train(scene_dir, run_dir, cfg)`` runs a whole training;
:class:`~warpsky.train.loop.Trainer` is one run's state with its one-step ``train_step``.
"""

from .config import PRESETS, RUN_VERSION, RunConfig, TrainConfig, preset

__all__ = ["PRESETS", "RUN_VERSION", "RunConfig", "TrainConfig", "preset"]
