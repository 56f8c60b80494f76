"""Motion model: every particle moves by the odometry increment plus AMCL-style noise in SE(3).

Same parameterisation as ``sequences/odometry.py`` (re-implemented here, vectorised, because ``filter/``
may not import ``sequences/``): for an increment of translation length d (m) and rotation angle theta
(rad),

    sigma_rot   = alpha1 * theta + alpha2 * d     (rad, per axis)
    sigma_trans = alpha3 * d     + alpha4 * theta (m, per axis)

and particle i moves to ``T_world_i @ T_prev_cur @ exp([rho_i, phi_i])``, rho ~ N(0, sigma_trans^2 I),
phi ~ N(0, sigma_rot^2 I): a right perturbation in the current camera frame. Floor sigmas are added in
quadrature (independent extra diffusion) so that a zero increment still spreads the particles a little.
This module uses the exact SE(3) exponential where ``sequences/odometry.py`` takes exp(xi) ~ (R(phi), rho);
at centimetre noise the two differ far below the noise itself.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import ConfigDict, Field

from reloc_io.settings import Settings

from .errors import FilterError
from .kernels import predict_poses, tangent_noise
from .se3 import rotation_angle, se3_exp_rows


class MotionNoise(Settings):
    """The motion model's noise (AMCL alphas, same meaning as sequences/odometry.py; floors added in quadrature)."""

    model_config = ConfigDict(frozen=False, validate_assignment=True)
    settings_error: ClassVar[type[Exception]] = FilterError
    settings_where: ClassVar[str] = "FilterConfig.motion"
    settings_field: ClassVar[str] = "{where}.{path}"

    alpha1: float = Field(0.05, description="rotation noise per radian of rotation")
    alpha2: float = Field(0.02, description="rotation noise (rad) per metre of translation")
    alpha3: float = Field(0.05, description="translation noise per metre of translation")
    alpha4: float = Field(0.01, description="translation noise (m) per radian of rotation")
    floor_trans_m: float = Field(0.01, description="added in quadrature: diffusion even for a zero increment, m")
    floor_rot_deg: float = Field(0.5, description="the same for rotation, degrees")
    no_odometry_trans_m: float = Field(0.05, description="translation sigma without odometry (T_prev_cur None), m")
    no_odometry_rot_deg: float = Field(3.0, description="rotation sigma without odometry, degrees")
    # Without odometry for a known time dt (a gap in a recording), a random walk whose spread grows with the
    # time elapsed, as a robot that kept moving unseen: sigma = rate * sqrt(dt), in place of the per-frame
    # sigmas above. sqrt(dt) makes the spread after a gap independent of how many frames fell into it.
    no_odometry_trans_m_per_sqrt_s: float = Field(0.2, description="translation random walk over a gap of known "
                                                  "duration, m per sqrt(s)")
    no_odometry_rot_deg_per_sqrt_s: float = Field(12.0, description="rotation random walk over such a gap, degrees "
                                                  "per sqrt(s)")

    def sigmas(self, T_prev_cur: np.ndarray | None, dt_s: float | None = None) -> tuple[float, float]:
        """(sigma_trans in m, sigma_rot in rad) for one increment, floors included.

        ``T_prev_cur`` None: no odometry; ``dt_s`` (seconds since the previous frame) grows the spread with
        the time elapsed (see the fields); without it the per-frame sigmas.
        """
        if T_prev_cur is None:
            if dt_s is None:
                return self.no_odometry_trans_m, math.radians(self.no_odometry_rot_deg)
            root = math.sqrt(max(dt_s, 0.0))
            return self.no_odometry_trans_m_per_sqrt_s * root, math.radians(self.no_odometry_rot_deg_per_sqrt_s * root)
        d = float(np.linalg.norm(T_prev_cur[:3, 3]))
        theta = float(rotation_angle(T_prev_cur[:3, :3]))
        sigma_rot = self.alpha1 * theta + self.alpha2 * d
        sigma_trans = self.alpha3 * d + self.alpha4 * theta
        return (math.hypot(sigma_trans, self.floor_trans_m),
                math.hypot(sigma_rot, math.radians(self.floor_rot_deg)))


def _tangent_noise(N: int, T_prev_cur: np.ndarray | None, noise: MotionNoise,
                   rng: np.random.Generator, dt_s: float | None = None) -> np.ndarray:
    """(6, N) perturbations [rho, phi], one particle per column, scaled by the increment's sigmas."""
    sigma_trans, sigma_rot = noise.sigmas(T_prev_cur, dt_s)
    return tangent_noise(rng, N, sigma_trans, sigma_rot)  # compiled; rng.standard_normal((6, N)), scaled


def predict(R_N33: np.ndarray, t_N3: np.ndarray, T_prev_cur: np.ndarray | None, noise: MotionNoise,
            rng: np.random.Generator, dt_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """New (R, t) of every particle after one increment (None: no odometry, pure diffusion, grown with
    ``dt_s`` when given: ``MotionNoise.sigmas``)."""
    N = len(R_N33)
    xi = _tangent_noise(N, T_prev_cur, noise, rng, dt_s)
    if T_prev_cur is None:
        R_inc, t_inc = np.eye(3), np.zeros(3)
    else:
        R_inc, t_inc = np.ascontiguousarray(T_prev_cur[:3, :3]), np.ascontiguousarray(T_prev_cur[:3, 3])
    R_new, t_new = np.empty((N, 3, 3)), np.empty((N, 3))
    # T_i @ T_prev_cur @ exp(xi_i) in one compiled pass (kernels.py says why); predict_numpy is the reference.
    predict_poses(np.ascontiguousarray(R_N33, dtype=float), np.ascontiguousarray(t_N3, dtype=float), R_inc, t_inc,
                  xi, R_new, t_new)
    return R_new, t_new


def predict_numpy(R_N33: np.ndarray, t_N3: np.ndarray, T_prev_cur: np.ndarray | None, noise: MotionNoise,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`predict` in plain numpy (the same draws from ``rng``): the reference the tests compare with."""
    N = len(R_N33)
    R_xi, t_xi = se3_exp_rows(_tangent_noise(N, T_prev_cur, noise, rng))
    if T_prev_cur is None:
        return np.matmul(R_N33, R_xi), t_N3 + np.einsum("nij,nj->ni", R_N33, t_xi)
    R_inc, t_inc = T_prev_cur[:3, :3], T_prev_cur[:3, 3]
    rows = R_N33.reshape(-1, 3)
    RR = (rows @ R_inc).reshape(N, 3, 3)
    t_new = t_N3 + (rows @ t_inc).reshape(N, 3) + np.einsum("nij,nj->ni", RR, t_xi)
    return np.matmul(RR, R_xi), t_new
