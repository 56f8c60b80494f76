"""Evaluation metrics on pose samples (pure numpy functions; Zangeneh et al. Sec. V-B).

- Recall at (0.1 m, 10 deg), (0.2 m, 15 deg), (0.3 m, 20 deg): a query counts when at least a fraction
  ``gamma`` of its samples lie within BOTH thresholds of the ground truth.
- Point estimate: arithmetic mean of the translations, chordal L2 mean of the rotations (Hartley et al.:
  the SVD projection of the summed matrices onto SO(3)); median errors of it over the queries.
- Where the true modes are known: mode coverage (fraction of modes that receive at least ``share`` of
  their fair share n/K of samples within the loosest threshold, each sample assigned to its nearest mode)
  and mode precision (fraction of samples within the loosest threshold of some true mode).
"""

from __future__ import annotations

import numpy as np

from sequences.geometry import chordal_mean, rotation_angle

THRESHOLDS = ((0.1, 10.0), (0.2, 15.0), (0.3, 20.0))  # (metres, degrees)
MODE_THRESHOLD = THRESHOLDS[-1]


def threshold_key(max_t_m: float, max_deg: float) -> str:
    return f"{max_t_m:g}m_{max_deg:g}deg"


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotations (broadcast over leading axes), degrees."""
    return np.degrees(rotation_angle(R_a, R_b))


def translation_error_m(t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(t_a - t_b, axis=-1)


def within(R_N33, t_N3, R_33, t_3, max_t_m: float, max_deg: float) -> np.ndarray:
    """Which samples lie within both thresholds of the pose (R_33, t_3)."""
    return (translation_error_m(t_N3, t_3) <= max_t_m) & (rotation_error_deg(R_N33, R_33) <= max_deg)


def query_hits(R_N33, t_N3, R_gt_33, t_gt_3, gamma: float, thresholds=THRESHOLDS) -> dict[str, bool]:
    """For one query: does a fraction >= gamma of the samples lie within each threshold pair?"""
    return {threshold_key(mt, md): bool(within(R_N33, t_N3, R_gt_33, t_gt_3, mt, md).mean() >= gamma)
            for mt, md in thresholds}


def recall(R_BN33, t_BN3, R_gt_B33, t_gt_B3, gamma: float, thresholds=THRESHOLDS) -> dict[str, float]:
    """Fraction of the B queries whose samples hit each threshold pair (see :func:`query_hits`)."""
    hits = [query_hits(R, t, Rg, tg, gamma, thresholds)
            for R, t, Rg, tg in zip(R_BN33, t_BN3, R_gt_B33, t_gt_B3, strict=True)]
    return {threshold_key(mt, md): float(np.mean([h[threshold_key(mt, md)] for h in hits]))
            for mt, md in thresholds}


def point_estimate(R_N33: np.ndarray, t_N3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return chordal_mean(R_N33), np.mean(t_N3, axis=0)


def point_errors(R_N33, t_N3, R_gt_33, t_gt_3) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees) of the samples' point estimate."""
    R, t = point_estimate(R_N33, t_N3)
    return float(translation_error_m(t, t_gt_3)), float(rotation_error_deg(R, R_gt_33))


def nearest_pose(R_N33, t_N3, T_K44, threshold=MODE_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """For each sample: the index of the nearest of K poses in max(t_err / max_t, r_err / max_deg), and whether
    it lies within both thresholds of it, (N,) each."""
    max_t, max_deg = threshold
    t_err = translation_error_m(t_N3[:, None, :], T_K44[None, :, :3, 3])  # (N, K)
    r_err = rotation_error_deg(R_N33[:, None], T_K44[None, :, :3, :3])  # (N, K)
    dist = np.maximum(t_err / max_t, r_err / max_deg)
    nearest = dist.argmin(1)
    return nearest, dist[np.arange(len(dist)), nearest] <= 1.0


def mode_scores(R_N33, t_N3, modes_K44, *, share: float = 0.25, threshold=MODE_THRESHOLD) -> tuple[float, float]:
    """(coverage, precision) of one query's samples against its K true modes (T_world_cam, (K, 4, 4)).

    Each sample is assigned to the mode nearest in max(t_err / max_t, r_err / max_deg); it counts for that
    mode only when within both thresholds. Coverage: fraction of modes with >= share * n / K such samples.
    Precision: fraction of samples within the thresholds of some true mode.
    """
    modes = np.asarray(modes_K44, dtype=float)
    if modes.ndim != 3 or modes.shape[1:] != (4, 4) or len(modes) == 0:
        raise ValueError(f"modes must have shape (K, 4, 4) with K >= 1, got {modes.shape}")
    nearest, close = nearest_pose(R_N33, t_N3, modes, threshold)
    counts = np.bincount(nearest[close], minlength=len(modes))
    coverage = float(np.mean(counts >= share * len(t_N3) / len(modes)))
    return coverage, float(close.mean())
