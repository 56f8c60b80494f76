"""The one sequence model every reader and scene produces.

Conventions (used across the whole project):
- ``T_world_cam``: 4x4 camera-to-world transform, float64; the camera uses OpenCV axes
  (x right, y down, z forward). A point ``p_cam`` maps to the world as ``T_world_cam @ p_cam``.
- ``T_prev_cur``: odometry increment, the current camera's pose in the previous camera's frame,
  so ``T_world_cur = T_world_prev @ T_prev_cur``.
- Images are uint8 RGB arrays of shape (H, W, 3).
- Depth, where a format has it: float32 (H, W) metres along the camera's z axis (not the ray), in the colour
  image's pixel grid as far as the format registers it; 0 where there is no measurement.
- Timestamps are seconds (float).
- Ground truth is optional: a robot's own recording has none. A frame without it has ``T_world_cam = None``,
  and its row of ``poses_N44`` is NaN; ``has_ground_truth_N`` says which frames have it (see
  ``ground_truth_summary``).
"""

from __future__ import annotations

from collections.abc import Iterator
from collections.abc import Sequence as _AbcSequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name for the calibration matrix
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the same camera after resizing the image to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    @staticmethod
    def from_dict(d: dict) -> Intrinsics:
        return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                          int(d["width"]), int(d["height"]))


@dataclass(frozen=True)
class InitialPose:
    """A pose given from outside the localizer: an operator's "2D Pose Estimate" in RViz or Foxglove, published
    on ``/initialpose`` (geometry_msgs/PoseWithCovarianceStamped), or a known start. A localizer re-seeds its
    belief there when it arrives, as nav2's AMCL does.

    ``covariance_66``: ROS's PoseWithCovariance order, (x, y, z, rotation about world X, Y, Z), in the world
    frame, m^2 and rad^2.
    """

    timestamp: float  # s, on the sequence's clock
    T_world_cam: np.ndarray  # 4x4
    covariance_66: np.ndarray  # 6x6

    def to_dict(self) -> dict:
        return {"timestamp": float(self.timestamp), "T_world_cam": np.asarray(self.T_world_cam).tolist(),
                "covariance_66": np.asarray(self.covariance_66).tolist()}


@dataclass
class Frame:
    """One camera frame with its ground truth and (optionally) odometry."""

    image: np.ndarray  # uint8 (H, W, 3), RGB
    T_world_cam: np.ndarray | None  # (4, 4) ground-truth camera-to-world; None: this frame has no ground truth
    timestamp: float  # seconds
    intrinsics: Intrinsics
    index: int = 0
    T_prev_cur: np.ndarray | None = None  # (4, 4) noisy odometry increment; None on the first frame
    kidnapped: bool = False  # the robot was carried away before this frame; odometry did not see it
    # Synthetic scenes only: every pose that renders exactly this image (the true posterior modes).
    true_modes_N44: np.ndarray | None = None
    flags: dict = field(default_factory=dict)
    depth_m: np.ndarray | None = None  # float32 (H, W) z-depth in metres, 0 = none; None: the format has none


class Sequence(_AbcSequence):
    """A finite, indexable, ordered collection of frames.

    Readers implement ``__len__``, ``_load(i)`` and ``poses_N44``; everything else is shared.
    ``poses_N44`` and ``timestamps_N`` must not decode images.
    """

    name: str = "sequence"
    format: str = "unknown"
    # The evaluation protocol's gamma (the fraction of samples that must be near the truth) where the data defines
    # one: a synthetic scene's own, kept when it is written to disk; None: the evaluation's default.
    recall_gamma: float | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        raise NotImplementedError

    def __len__(self) -> int:
        raise NotImplementedError

    def _load(self, i: int) -> Frame:
        raise NotImplementedError

    @property
    def poses_N44(self) -> np.ndarray:
        """Ground-truth ``T_world_cam`` of every frame, shape (N, 4, 4); NaN rows where a frame has none."""
        raise NotImplementedError

    @property
    def has_ground_truth_N(self) -> np.ndarray:
        """Which frames have a ground-truth pose (bool, shape (N,))."""
        return np.all(np.isfinite(self.poses_N44), axis=(1, 2))

    @property
    def timestamps_N(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def initial_poses(self) -> tuple[InitialPose, ...]:
        """Poses given from outside during the recording (a bag's /initialpose), in stamp order; none by default.
        A view of another sequence (frames cut, spliced) has none of its source's: their stamps may fall
        anywhere in it."""
        return ()

    @property
    def kidnapped_N(self) -> np.ndarray:
        """Frames before which the robot was carried away (synthetic and recorded runs know; datasets don't)."""
        return np.zeros(len(self), bool)

    @property
    def odometry_gaps(self) -> list[tuple[int, int]]:
        """Runs of frames without odometry after the first, as (first, last) frame indices (inclusive).

        Readers that know (recorded bags) override it; the default says none.
        """
        return []

    def info(self) -> dict:
        """Format-specific facts for ``reloc info`` (topics, splits, ...)."""
        return {}

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        return self._load(i % n)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self._load(i)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, frames={len(self)})"


class SequenceView(Sequence):
    """A sequence made from another (``src``): the camera and the evaluation protocol are the source's."""

    src: Sequence

    @property
    def intrinsics(self) -> Intrinsics:
        return self.src.intrinsics

    @property
    def recall_gamma(self) -> float | None:
        return self.src.recall_gamma


def ground_truth_summary(seq: Sequence) -> str:
    """"all N frames", "none", or "K of N frames" for ``reloc info`` and the run reports."""
    n = len(seq)
    k = int(np.count_nonzero(seq.has_ground_truth_N))
    if k == n:
        return f"all {n} frames"
    return "none" if k == 0 else f"{k} of {n} frames"
