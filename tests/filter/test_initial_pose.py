"""Seeding at a pose given from outside: the Gaussian draws, and what the filter forgets."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from filter import FilterConfig, FilterError, ParticleFilter, gaussian_poses

from .oracle import oracle_samples, pose

T0 = pose(1.0, 2.0, 0.5)


def test_draws_have_the_mean_and_the_covariance_asked_for():
    A = np.random.default_rng(1).normal(0, 0.1, (6, 6))
    cov = A @ A.T  # correlated between translation and rotation, as a covariance carried from a base frame is
    R, t = gaussian_poses(T0, cov, 40_000, np.random.default_rng(0))
    # phi: the rotation about world axes that takes the mean to each draw (R = Rot(phi) @ R0)
    phi = Rotation.from_matrix(R @ T0[:3, :3].T).as_rotvec()
    xi = np.concatenate([t - T0[:3, 3], phi], axis=1)
    assert np.allclose(xi.mean(axis=0), 0.0, atol=0.01)
    assert np.allclose(np.cov(xi.T), cov, atol=0.05 * np.abs(cov).max())


def test_a_zero_row_is_held_exactly():
    cov = np.diag([0.04, 0.04, 0.0, 0.0, 0.0, 0.03])  # an operator's "2D Pose Estimate": x, y and yaw only
    R, t = gaussian_poses(T0, cov, 1000, np.random.default_rng(0))
    assert np.allclose(t[:, 2], T0[2, 3]) and t[:, 0].std() > 0.15
    phi = Rotation.from_matrix(R @ T0[:3, :3].T).as_rotvec()
    assert np.allclose(phi[:, :2], 0.0, atol=1e-12) and phi[:, 2].std() > 0.1


@pytest.mark.parametrize("cov, match", [(np.diag([0.1, 0.1, 0.1, 0.1, 0.1, -0.1]), "positive semi-definite"),
                                        (np.eye(3), r"\(6, 6\)"), (np.full((6, 6), np.nan), r"\(6, 6\)")])
def test_a_bad_covariance_raises(cov, match):
    with pytest.raises(FilterError, match=match):
        gaussian_poses(T0, cov, 10, np.random.default_rng(0))


def test_initialize_at_forgets_the_belief_and_the_averages():
    rng = np.random.default_rng(0)
    pf = ParticleFilter(FilterConfig(n_particles=800), np.random.default_rng(0))
    far = pose(-3.0, 0.0, 0.0)
    pf.initialize(*oracle_samples(far[None], 200, rng))
    for _ in range(3):
        pf.step(np.eye(4), *oracle_samples(far[None], 200, rng))
    assert pf.w_slow is not None
    pf.initialize_at(T0, np.diag([0.01] * 3 + [1e-3] * 3))
    assert pf.w_slow is None and pf.w_fast is None
    ps = pf.particles
    assert np.allclose(ps.weights(), 1 / 800)
    assert np.linalg.norm(ps.t_N3.mean(axis=0) - T0[:3, 3]) < 0.02 and 0.07 < ps.t_N3[:, 0].std() < 0.13
    # the next step reports the pose given, not the old belief
    res = pf.step(np.eye(4), *oracle_samples(T0[None], 200, rng))
    assert np.linalg.norm(res.estimate.T_world_cam[:3, 3] - T0[:3, 3]) < 0.05
