"""Sequence-level metrics of a localization run: convergence, recovery after kidnapping, ATE."""

from __future__ import annotations

import numpy as np

from sequences.geometry import invert_T, rotation_angle


def pose_errors(T_est_N44: np.ndarray, T_gt_N44: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation error (m) and geodesic rotation error (deg) per frame."""
    t_err = np.linalg.norm(T_est_N44[:, :3, 3] - T_gt_N44[:, :3, 3], axis=1)
    return t_err, np.degrees(rotation_angle(T_est_N44[:, :3, :3], T_gt_N44[:, :3, :3]))


def unseen_jump(T_world_prev: np.ndarray, T_world_cur: np.ndarray, T_prev_cur_odo: np.ndarray | None
                ) -> tuple[float, float] | None:
    """How far the ground truth moved beyond what the odometry reported between two frames: the translation
    (m) and rotation (deg) of ``odo^-1 @ (T_world_prev^-1 @ T_world_cur)``. None where either is unknown."""
    if T_prev_cur_odo is None or not (np.all(np.isfinite(T_world_prev)) and np.all(np.isfinite(T_world_cur))):
        return None
    D = invert_T(np.asarray(T_prev_cur_odo, float)) @ invert_T(T_world_prev) @ T_world_cur
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3])))


def first_stable(ok_N: np.ndarray, start: int, hold: int) -> int | None:
    """First frame >= start from which ``ok`` holds for at least ``hold`` consecutive frames."""
    for i in range(start, len(ok_N) - hold + 1):
        if ok_N[i:i + hold].all():
            return i
    return None


def sequence_metrics(t_err_N: np.ndarray, r_err_N: np.ndarray, kidnap_frames: list[int], *,
                     t_thresh_m: float = 0.3, r_thresh_deg: float = 20.0, hold: int = 20) -> dict:
    """Convergence and recovery by the same rule: error under the thresholds for ``hold`` frames.

    ATE (RMSE of the translation error) counts frames after convergence, leaving out each window from a
    kidnapping to its re-convergence (the filter cannot know it was moved until it sees it).
    """
    ok = (t_err_N < t_thresh_m) & (r_err_N < r_thresh_deg)
    n = len(ok)
    converged = first_stable(ok, 0, hold)
    recovered, recovery = [], []
    for k in kidnap_frames:
        j = first_stable(ok, k, hold)
        recovered.append(j)
        recovery.append(None if j is None else j - k)
    include = np.zeros(n, bool)
    if converged is not None:
        include[converged:] = True
        for k, j in zip(kidnap_frames, recovered, strict=True):
            include[k:(n if j is None else j)] = False
    ate = float(np.sqrt(np.mean(t_err_N[include] ** 2))) if include.any() else None
    return {
        "frames": int(n),
        "converged_frame": converged,
        "kidnap_frames": [int(k) for k in kidnap_frames],
        "recovered_frames": recovered,
        "recovery_frames": recovery,
        "ate_rmse_m": ate,
        "ate_frames": int(include.sum()),
        "median_translation_m": float(np.median(t_err_N)) if n else None,
        "median_rotation_deg": float(np.median(r_err_N)) if n else None,
        "localized_fraction": float(ok.mean()) if n else 0.0,
    }
