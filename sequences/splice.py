"""Stretches of one recording played back as one: a kidnapping that only the ground truth shows.

Real recordings never carry a "kidnapped" flag; a robot that is carried away shows it only as a jump of the
ground truth that the odometry did not see. ``SplicedSequence`` makes such a recording from any sequence with
ground truth: it plays ``stretches`` (ranges of frame indices) one after the other and, at every seam, reports
the odometry step of the frame before the seam (a normal step) instead of the jump. Inside a stretch each
frame keeps its own odometry (``Frame.T_prev_cur`` of the source: exact or noisy, as the source gives it).
Frames are re-stamped ``i / rate_hz`` so that time runs on across the seams.

Written for the measurement of recovery on real data (``reloc localize`` finds the seam from ground truth and
odometry, see ``LocalizeConfig.kidnap_jump_m``), and for tests.
"""

from __future__ import annotations

import numpy as np

from ._common import OptionError, checked_number
from .base import Frame, Sequence, SequenceView
from .geometry import invert_T


class SplicedSequence(SequenceView):
    """``stretches`` of ``src`` (each a ``range`` of its frame indices), in order, with a hidden jump per seam."""

    format = "spliced"

    def __init__(self, src: Sequence, stretches: list[range], *, rate_hz: float = 30.0, name: str | None = None):
        if len(stretches) < 1:
            raise OptionError(f"{src.name}: give at least one stretch of frames to splice")
        n_src = len(src)
        for r in stretches:
            if len(r) == 0 or r.step != 1 or r.start < 0 or r.stop > n_src:
                raise OptionError(f"{src.name}: stretch {r.start}:{r.stop} is empty or outside the "
                                  f"recording's {n_src} frames")
        try:
            self.rate_hz = checked_number(rate_hz, float, lo=0, lo_open=True)
        except ValueError as exc:
            raise OptionError(f"{src.name}: rate_hz: {exc}") from None
        self.src = src
        self.stretches = list(stretches)
        self.index_N = np.concatenate([np.arange(r.start, r.stop) for r in self.stretches])
        self.seams = list(np.cumsum([len(r) for r in self.stretches])[:-1])  # first frame after each jump
        self.name = name or f"{src.name} spliced " + ", ".join(f"{r.start}:{r.stop}" for r in self.stretches)
        self._poses = np.asarray(src.poses_N44)[self.index_N]

    def __len__(self) -> int:
        return len(self.index_N)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses

    @property
    def timestamps_N(self) -> np.ndarray:
        return np.arange(len(self)) / self.rate_hz

    def _odometry(self, i: int, source: Frame) -> np.ndarray | None:
        """The source frame's own increment; at a seam, the true step of the frame before it (a normal step)."""
        if i == 0:
            return None
        if i in self.seams:
            return np.eye(4) if i < 2 else invert_T(self._poses[i - 2]) @ self._poses[i - 1]
        if source.T_prev_cur is None:  # the source starts a segment here: its true step
            return invert_T(self._poses[i - 1]) @ self._poses[i]
        return source.T_prev_cur

    def _load(self, i: int) -> Frame:
        f = self.src[int(self.index_N[i])]
        return Frame(image=f.image, T_world_cam=self._poses[i].copy(), timestamp=i / self.rate_hz,
                     intrinsics=f.intrinsics, index=i, T_prev_cur=self._odometry(i, f), depth_m=f.depth_m,
                     flags={**f.flags, "source_index": int(self.index_N[i])})

    def info(self) -> dict:
        return {"source": self.src.name, "stretches": [f"{r.start}:{r.stop}" for r in self.stretches],
                "seams (hidden jumps before these frames)": self.seams}
