"""A sequence with part or all of its ground truth withheld: a robot's own recording made from a dataset.

A robot in the field records images and odometry, never its true pose. ``WithoutGroundTruth`` plays any
sequence with its ground truth removed (everywhere, or outside ``keep_N``), the odometry left as the source
gives it, so that the field workflow (train on a mapping run, localize a later run that has no poses, score the
output against poses kept aside) can be shown and tested on data that has ground truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ._common import OptionError
from .base import Frame, Sequence, SequenceView


class WithoutGroundTruth(SequenceView):
    """``src`` with ``T_world_cam`` None (and NaN ``poses_N44`` rows) wherever ``keep_N`` is False (default:
    everywhere). Images, stamps, odometry, depth and kidnap flags are the source's; true modes are dropped
    with the poses they describe."""

    def __init__(self, src: Sequence, keep_N: np.ndarray | None = None, *, name: str | None = None):
        n = len(src)
        keep = np.zeros(n, bool) if keep_N is None else np.asarray(keep_N, bool)
        if keep.shape != (n,):
            raise OptionError(f"{src.name}: keep_N: expected {n} flags, got shape {keep.shape}")
        self.src, self._keep = src, keep & src.has_ground_truth_N
        self.format = src.format
        self.name = name or src.name
        poses = np.asarray(src.poses_N44, float).copy()
        poses[~self._keep] = np.nan
        self._poses = poses

    def __len__(self) -> int:
        return len(self.src)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses.copy()

    @property
    def timestamps_N(self) -> np.ndarray:
        return self.src.timestamps_N

    @property
    def kidnapped_N(self) -> np.ndarray:
        return self.src.kidnapped_N

    @property
    def initial_poses(self):  # an operator's input is not ground truth: kept, at the source's own stamps
        return self.src.initial_poses

    @property
    def odometry_gaps(self) -> list[tuple[int, int]]:
        return self.src.odometry_gaps

    def _load(self, i: int) -> Frame:
        frame = self.src[i]
        if self._keep[i]:
            return frame
        return replace(frame, T_world_cam=None, true_modes_N44=None)

    def info(self) -> dict:
        return {**self.src.info(), "ground_truth_withheld": int((~self._keep).sum())}
