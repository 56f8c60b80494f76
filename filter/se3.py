"""Vectorised SE(3) helpers on (R, t) arrays; the exponential by hand (see se3_exp), scipy's Rotation for the log.

Tangent vectors are ``xi = [rho, phi]`` (translation part first, then the rotation vector), the same
order as ``sequences/odometry.py``. ``exp`` is the exact SE(3) exponential: rotation ``exp(phi)`` and
translation ``V(phi) @ rho`` with V the left Jacobian of SO(3); ``log`` is its inverse for rotation
angles below pi. Transforms, rotation angles and chordal means live in ``sequences.geometry`` (one home for
every layer) and are re-exported here.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sequences.geometry import chordal_mean, make_T, project_to_so3, rotation_angle

__all__ = ["chordal_mean", "compose", "cross", "make_T", "project_to_so3", "rotation_angle", "se3_exp", "se3_exp_rows",
           "se3_log", "split_T"]

_SMALL_ANGLE = 1e-4  # below this (rad) the Jacobian coefficients use their Taylor series


def _as_batch(x: np.ndarray, tail: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    x = np.asarray(x, dtype=float)
    single = x.shape == tail
    return (x[None] if single else x), single


def cross(a_N3: np.ndarray, b_N3: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays; np.cross's axis bookkeeping outweighs the arithmetic at N = 2000."""
    a0, a1, a2 = a_N3[:, 0], a_N3[:, 1], a_N3[:, 2]
    b0, b1, b2 = b_N3[:, 0], b_N3[:, 1], b_N3[:, 2]
    out = np.empty(np.broadcast_shapes(a_N3.shape, b_N3.shape))
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def _exp_coeffs(theta_N: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cos t, A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3, with series near zero."""
    small = theta_N < _SMALL_ANGLE
    t = np.where(small, 1.0, theta_N)
    c, s = np.cos(theta_N), np.sin(t)
    t2 = t * t
    A = s / t
    B = (1.0 - c) / t2  # where small, overwritten below
    C = (t - s) / (t2 * t)
    if small.any():
        s2 = theta_N[small] ** 2
        A[small] = 1.0 - s2 / 6.0
        B[small] = 0.5 - s2 / 24.0
        C[small] = 1.0 / 6.0 - s2 / 120.0
    return c, A, B, C


def se3_exp(xi_N6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SE(3) exponential of ``xi = [rho, phi]`` (N, 6) or (6,) -> (R (N, 3, 3), t (N, 3)) or unbatched.

    Rodrigues' formula written out per matrix entry, R = cos(t) I + A [phi]x + B phi phi^T, and the left
    Jacobian applied without forming it, V rho = (1 - C t^2) rho + B (phi x rho) + C (phi . rho) phi. By hand
    rather than scipy's ``Rotation.from_rotvec`` because that goes through quaternions and the Jacobian then
    needs its own trigonometry: one pass over sin/cos for both is about half the time at N = 2000 (the motion
    model calls this for every particle on every frame; see benchmarks/bench_filter.py).
    """
    xi, single = _as_batch(xi_N6, (6,))
    if xi.ndim != 2 or xi.shape[1] != 6:
        raise ValueError(f"se3_exp: expected shape (N, 6) or (6,), got {np.shape(xi_N6)}")
    R, t = se3_exp_rows(np.ascontiguousarray(xi.T))  # (6, N): contiguous rows for the per-entry arithmetic
    return (R[0], t[0]) if single else (R, t)


def se3_exp_rows(xi_6N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`se3_exp` of tangent vectors stored as the COLUMNS of a (6, N) array (rows rho_x .. phi_z)."""
    r0, r1, r2, x, y, z = xi_6N
    theta2 = x * x + y * y + z * z
    c, A, B, C = _exp_coeffs(np.sqrt(theta2))
    Bx, By, Bz = B * x, B * y, B * z
    Ax, Ay, Az = A * x, A * y, A * z
    Bxy, Bxz, Byz = Bx * y, Bx * z, By * z
    R = np.empty((len(c), 3, 3))
    R[:, 0, 0] = c + Bx * x
    R[:, 0, 1] = Bxy - Az
    R[:, 0, 2] = Bxz + Ay
    R[:, 1, 0] = Bxy + Az
    R[:, 1, 1] = c + By * y
    R[:, 1, 2] = Byz - Ax
    R[:, 2, 0] = Bxz - Ay
    R[:, 2, 1] = Byz + Ax
    R[:, 2, 2] = c + Bz * z
    k = 1.0 - C * theta2
    d = C * (x * r0 + y * r1 + z * r2)
    t = np.empty((len(c), 3))
    t[:, 0] = k * r0 + (By * r2 - Bz * r1) + d * x
    t[:, 1] = k * r1 + (Bz * r0 - Bx * r2) + d * y
    t[:, 2] = k * r2 + (Bx * r1 - By * r0) + d * z
    return R, t


def se3_log(R_N33: np.ndarray, t_N3: np.ndarray) -> np.ndarray:
    """Inverse of :func:`se3_exp`: (N, 3, 3), (N, 3) -> (N, 6) (or unbatched (3, 3), (3,) -> (6,))."""
    R, single = _as_batch(R_N33, (3, 3))
    t, _ = _as_batch(t_N3, (3,))
    phi = Rotation.from_matrix(R).as_rotvec()
    theta = np.linalg.norm(phi, axis=1)
    # V^-1 = I - phi^/2 + c phi^2 with c = (1 - theta sin(theta) / (2 (1 - cos(theta)))) / theta^2,
    # which tends to 1/12 at theta = 0.
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta * theta / 720.0,
                 (1.0 - th * np.sin(th) / (2.0 * (1.0 - np.cos(th)))) / (th * th))
    c1 = cross(phi, t)
    rho = t - 0.5 * c1 + c[:, None] * cross(phi, c1)
    xi = np.concatenate([rho, phi], axis=1)
    return xi[0] if single else xi


def split_T(T_N44: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 transform(s) -> (R, t) copies."""
    T = np.asarray(T_N44, dtype=float)
    return T[..., :3, :3].copy(), T[..., :3, 3].copy()


def compose(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_a, t_a) @ (R_b, t_b) for broadcastable batches: R = R_a R_b, t = R_a t_b + t_a."""
    R = np.matmul(R_a, R_b)
    t = np.einsum("...ij,...j->...i", R_a, t_b) + t_a
    return R, t
