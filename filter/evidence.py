"""Evidence over time for re-injection: is the robot somewhere else, or is this view just unfamiliar?

Augmented MCL injects particles whenever the measurement likelihood drops. A learned single-image posterior
makes that drop happen for two different reasons: the robot was carried away (a kidnapping: relocalize), or
the image is one the network has not learned (a view off the training path: its samples are confidently wrong,
and they jump from frame to frame). Injecting at such samples throws a good odometry track away.

The rule kept here tells them apart by what a kidnapping does and an unfamiliar view does not: over several
frames, the proposal's samples keep naming *one* place, and that place moves exactly as the odometry says.

``PlaceTrack`` follows the proposal's largest mode (its share at least the ambiguity gate's): each frame the
tracked place is moved by the odometry increment and compared with this frame's top mode; within
``gate_m`` / ``gate_deg`` the run of agreeing frames grows by one (and the place becomes this frame's mode),
otherwise the run starts again at this frame's mode (or at none, for an ambiguous frame). A filter that is lost
injects only once the run is ``min_frames`` long and the place disagrees with the belief (its particles hold
under ``max_belief_support`` of the weight within the gate of the place): one confident frame, or a run of
frames whose proposals jump around, is not a kidnapping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .se3 import chordal_mean, make_T, rotation_angle


@dataclass
class TopMode:
    """The largest mode of a sample set."""

    T_world_cam: np.ndarray  # (4, 4) mean translation, chordal mean rotation of its samples
    share: float  # its share of the samples
    members_M: np.ndarray  # bool (M,): which samples belong to it


def top_mode(R_M33: np.ndarray, t_M3: np.ndarray, labels_M: np.ndarray) -> TopMode:
    """The largest of the modes ``labels_M`` (0..K-1 per sample, from the measurement's clustering)."""
    counts = np.bincount(labels_M)
    k = int(np.argmax(counts))
    members = labels_M == k
    return TopMode(make_T(chordal_mean(R_M33[members]), t_M3[members].mean(0)), float(counts[k] / len(labels_M)),
                   members)


@dataclass
class PlaceTrack:
    """The place the proposal has named on consecutive frames (None: none yet), and for how many frames."""

    T_world_cam: np.ndarray | None = None
    frames: int = 0

    def update(self, T_prev_cur: np.ndarray | None, mode: TopMode | None, *, min_share: float, gate_m: float,
               gate_deg: float) -> None:
        """One frame: ``mode`` is this frame's top proposal mode (None: no proposal this frame)."""
        if mode is None or mode.share < min_share:
            self.T_world_cam, self.frames = None, 0  # an ambiguous frame names no place
            return
        if self.T_world_cam is not None:
            moved = self.T_world_cam if T_prev_cur is None else self.T_world_cam @ T_prev_cur
            near = np.linalg.norm(moved[:3, 3] - mode.T_world_cam[:3, 3]) <= gate_m
            if near and rotation_angle(moved[:3, :3], mode.T_world_cam[:3, :3]) <= math.radians(gate_deg):
                self.T_world_cam, self.frames = mode.T_world_cam, self.frames + 1
                return
        self.T_world_cam, self.frames = mode.T_world_cam, 1


def belief_support(R_N33: np.ndarray, t_N3: np.ndarray, w_N: np.ndarray, T_place: np.ndarray, gate_m: float,
                   gate_deg: float) -> float:
    """The weight of the particles within ``gate_m`` / ``gate_deg`` of ``T_place``: how much the belief already
    holds the place the proposal names."""
    near = np.linalg.norm(t_N3 - T_place[:3, 3], axis=1) <= gate_m
    if not near.any():
        return 0.0
    idx = np.flatnonzero(near)
    ang = rotation_angle(R_N33[idx], T_place[:3, :3])
    return float(w_N[idx[ang <= math.radians(gate_deg)]].sum())
