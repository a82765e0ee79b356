"""Training-camera refinement (``TrainConfig.lr_pose``): one small rigid correction per training
photo, learnt with the scene (:mod:`warpsky.camera_pose` applies it)."""

from __future__ import annotations

import torch
from torch import nn

from warpsky.camera_pose import stored_to_world


class PoseRefiner(nn.Module):
    """``delta`` [n, 6], one row per training photo, zero at the start (the scene's poses): a
    rotation vector [rad] and a translation in scene extents, both in the camera's frame.
    ``correction(row)`` [6] is the row with its translation in world units, what a camera's
    ``pose_delta`` holds (:mod:`warpsky.camera_pose`)."""

    def __init__(self, n: int, extent: float):
        super().__init__()
        self.delta = nn.Parameter(torch.zeros(n, 6))
        self.register_buffer("unit", stored_to_world(extent))

    def correction(self, row: int) -> torch.Tensor:
        return self.delta[row] * self.unit
