"""Proposal samples: perturbing given samples into particles, a Gaussian about a given pose (an initial pose),
and the uniform baseline proposal."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from sequences.geometry import negative_eigenvalue

from .errors import FilterError
from .se3 import se3_exp


def draw_from_samples(R_M33: np.ndarray, t_M3: np.ndarray, n: int, rng: np.random.Generator,
                      sigma_trans_m: float, sigma_rot_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` particles: samples drawn uniformly with replacement, each moved by a right perturbation
    exp([rho, phi]) with rho ~ N(0, sigma_trans^2 I), phi ~ N(0, sigma_rot^2 I) (the KDE's own kernel, so the
    particles are a draw from the KDE of the samples)."""
    idx = rng.integers(0, len(R_M33), size=n)
    xi = rng.standard_normal((n, 6))
    xi[:, :3] *= sigma_trans_m
    xi[:, 3:] *= math.radians(sigma_rot_deg)
    R_xi, t_xi = se3_exp(xi)
    R = R_M33[idx]
    return np.matmul(R, R_xi), t_M3[idx] + np.einsum("nij,nj->ni", R, t_xi)


def gaussian_poses(T_world_cam_44: np.ndarray, covariance_66: np.ndarray, n: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` poses about ``T_world_cam_44`` drawn from a Gaussian with ``covariance_66`` -> (R (n, 3, 3), t (n, 3)).

    The covariance is ROS's PoseWithCovariance's: (x, y, z, rotation about world X, Y, Z), in the world frame
    (m^2, rad^2): t = t0 + rho, R = Rot(phi) @ R0 with [rho, phi] ~ N(0, covariance). Zero rows (an operator's
    "2D Pose Estimate" fixes z, roll and pitch) give particles that agree exactly there. The covariance is
    symmetrised and negative eigenvalues (rounding) are clipped to 0, so any positive semi-definite one works.
    """
    T = np.asarray(T_world_cam_44, dtype=float)
    C = np.asarray(covariance_66, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise FilterError(f"gaussian_poses: T_world_cam_44: expected a finite (4, 4) pose, got shape {T.shape}")
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        raise FilterError(f"gaussian_poses: covariance_66: expected a finite (6, 6) matrix, got shape {C.shape}")
    bad = negative_eigenvalue(C)
    if bad is not None:
        raise FilterError(f"gaussian_poses: covariance_66 is not positive semi-definite (eigenvalue {bad:.3g})")
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    L = V * np.sqrt(np.clip(lam, 0.0, None))  # C = L @ L.T
    xi = rng.standard_normal((n, 6)) @ L.T
    R_phi, _ = se3_exp(np.concatenate([np.zeros((n, 3)), xi[:, 3:]], axis=1))  # rotation part only
    return np.matmul(R_phi, T[:3, :3]), T[:3, 3] + xi[:, :3]


def uniform_poses(n: int, rng: np.random.Generator, lo_3, hi_3, R_base_33: np.ndarray | None = None,
                  rotation: str = "yaw") -> tuple[np.ndarray, np.ndarray]:
    """Poses uniform over a box of positions -> (R (n, 3, 3), t (n, 3)), camera-to-world.

    Translation: uniform in the axis-aligned box [lo_3, hi_3] (a zero-width axis, e.g. the fixed camera
    height of the ceiling scene, stays fixed). Rotation:
      - ``"yaw"``: ``Rz(yaw) @ R_base`` with yaw uniform in [-pi, pi): a uniform heading about the WORLD z
        axis applied to the base orientation (identity by default; for the ceiling scene, whose camera
        looks up along world +z, identity is the level camera).
      - ``"full"``: uniform (Haar) rotations from ``scipy Rotation.random`` with this generator, times
        ``R_base`` (still uniform).
    """
    lo = np.asarray(lo_3, dtype=float).reshape(3)
    hi = np.asarray(hi_3, dtype=float).reshape(3)
    if np.any(hi < lo) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise FilterError(f"uniform_poses: need finite lo_3 <= hi_3, got lo {lo.tolist()}, hi {hi.tolist()}")
    R_base = np.eye(3) if R_base_33 is None else np.asarray(R_base_33, dtype=float)
    t = lo + (hi - lo) * rng.random((n, 3))
    if rotation == "yaw":
        R = Rotation.from_euler("z", rng.uniform(-math.pi, math.pi, (n, 1))).as_matrix()
    elif rotation == "full":
        R = Rotation.random(n, random_state=rng).as_matrix()  # random_state: accepted by scipy 1.11 and later
    else:
        raise FilterError(f"uniform_poses: rotation must be 'yaw' or 'full', got {rotation!r}")
    return R.reshape(n, 3, 3) @ R_base, t
