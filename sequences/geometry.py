"""SE(3) helpers on arrays, the one home of what every layer needs (transforms, rotation angles, chordal means);
rotation parametrisations through scipy. ``filter/`` imports these too: pure numpy, no I/O."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import FormatError


def make_T(R_N33: np.ndarray, t_N3: np.ndarray) -> np.ndarray:
    """Stack rotations and translations into 4x4 transforms ((N, 4, 4), or (4, 4) for one pose)."""
    R = np.asarray(R_N33, dtype=float)
    t = np.asarray(t_N3, dtype=float)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray | None = None) -> np.ndarray:
    """Geodesic angle (rad) of R_a, or between R_a and R_b, from the trace (broadcasts over batches)."""
    if R_b is None:
        tr = np.trace(R_a, axis1=-2, axis2=-1)
    else:
        tr = np.einsum("...ij,...ij->...", R_a, R_b)  # trace(R_a^T R_b)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def project_to_so3(M_N33: np.ndarray) -> np.ndarray:
    """Nearest rotation(s) in Frobenius norm (SVD, determinant fixed to +1)."""
    U, _, Vt = np.linalg.svd(M_N33)
    # det(U V^T) = sign(det M) as the singular values are >= 0 (for a few matrices np.linalg.det is much cheaper
    # than a triple product through np.cross, whose axis bookkeeping dominates).
    d = np.sign(np.linalg.det(M_N33))
    d = np.where(d == 0, 1.0, d)
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def chordal_mean(R_N33: np.ndarray, w_N: np.ndarray | None = None) -> np.ndarray:
    """Chordal L2 mean of rotations: SVD projection of their (weighted) arithmetic mean."""
    R = np.asarray(R_N33, dtype=float)
    M = R.mean(axis=0) if w_N is None else np.einsum("n,nij->ij", np.asarray(w_N, float), R)
    return project_to_so3(M)


def invert_T(T_44: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (works on (..., 4, 4))."""
    R = T_44[..., :3, :3]
    t = T_44[..., :3, 3]
    out = np.zeros_like(T_44)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def T_from_quat_wxyz(q_wxyz, t_3) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    # scipy wants x, y, z, w; the files give w first.
    return make_T(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), np.asarray(t_3, float))


def quat_wxyz_from_R(R_33: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R_33).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def check_pose(T_44: np.ndarray, path: str | Path, *, line: int | None = None, field: str = "pose",
               tol: float = 1e-3) -> np.ndarray:
    """Validate a 4x4 rigid transform read from ``path``; raise FormatError naming the place."""
    T = np.asarray(T_44, dtype=float)
    if T.shape != (4, 4):
        raise FormatError(path, f"expected a 4x4 matrix, got shape {T.shape}", line=line, field=field)
    if not np.all(np.isfinite(T)):
        raise FormatError(path, "pose contains NaN or inf", line=line, field=field)
    R = T[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise FormatError(path, f"rotation is not orthonormal (|R^T R - I| = {err:.2g}, det = "
                          f"{np.linalg.det(R):.3f})", line=line, field=field)
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise FormatError(path, f"last row must be 0 0 0 1, got {T[3].tolist()}", line=line, field=field)
    # Re-orthonormalise the few-1e-6 errors text files carry.
    U, _, Vt = np.linalg.svd(R)
    T = T.copy()
    T[:3, :3] = U @ Vt
    return T


def check_quat(q_wxyz, path: str | Path, *, line: int | None = None, field: str = "quaternion",
               tol: float = 1e-2) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    if not np.all(np.isfinite(q)):
        raise FormatError(path, "quaternion contains NaN or inf", line=line, field=field)
    n = np.linalg.norm(q)
    if abs(n - 1.0) > tol:
        raise FormatError(path, f"quaternion is not unit length (norm {n:.4f})", line=line, field=field)
    return q / n


def trajectory_length_m(poses_N44: np.ndarray) -> float:
    if len(poses_N44) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(poses_N44[:, :3, 3], axis=0), axis=1).sum())


def negative_eigenvalue(C_NN: np.ndarray) -> float | None:
    """The most negative eigenvalue of the symmetrised covariance ``C_NN`` where it is not positive semi-definite
    beyond rounding (below -1e-9 of its largest), else None. One rule for every covariance read or drawn from."""
    lam = np.linalg.eigvalsh(0.5 * (C_NN + C_NN.T))
    return float(lam.min()) if lam.min() < -1e-9 * max(1.0, float(lam.max())) else None
