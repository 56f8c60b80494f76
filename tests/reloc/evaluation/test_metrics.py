"""Metrics on hand-made samples: recall with gamma, point estimates, mode coverage and precision."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reloc.evaluation import metrics
from sequences.geometry import chordal_mean


def rz(deg):
    return Rotation.from_euler("z", np.atleast_1d(deg)[:, None], degrees=True).as_matrix()  # (N, 3, 3)


def pose(x, yaw=0.0):
    T = np.eye(4)
    T[:3, :3] = rz(yaw)[0]
    T[0, 3] = x
    return T


def test_rotation_error_is_the_geodesic_angle():
    assert metrics.rotation_error_deg(rz(30)[0], np.eye(3)) == pytest.approx(30)
    assert metrics.rotation_error_deg(rz(-170)[0], rz(170)[0]) == pytest.approx(20)
    R = Rotation.from_rotvec([0.3, -0.4, 0.5]).as_matrix()
    assert metrics.rotation_error_deg(R, R) == pytest.approx(0, abs=1e-5)


def test_recall_counts_a_query_only_with_gamma_of_samples_within_both_thresholds():
    n = 100
    R = np.repeat(np.eye(3)[None], n, 0)
    t = np.full((n, 3), 5.0)  # far away ...
    t[:15] = [0.05, 0, 0]  # ... except 15 % within 0.1 m
    hits = metrics.query_hits(R, t, np.eye(3), np.zeros(3), gamma=0.1)
    assert hits == {"0.1m_10deg": True, "0.2m_15deg": True, "0.3m_20deg": True}
    assert not any(metrics.query_hits(R, t, np.eye(3), np.zeros(3), gamma=0.2).values())
    R[:15] = rz(12)  # right place, but rotated 12 deg: only the 15 and 20 deg thresholds accept
    hits = metrics.query_hits(R, t, np.eye(3), np.zeros(3), gamma=0.1)
    assert hits == {"0.1m_10deg": False, "0.2m_15deg": True, "0.3m_20deg": True}


def test_recall_averages_over_queries():
    R = np.repeat(np.eye(3)[None, None], 2, 0).repeat(10, 1)
    t = np.zeros((2, 10, 3))
    t[1] += 1.0  # the second query's samples are 1 m off
    r = metrics.recall(R, t, np.repeat(np.eye(3)[None], 2, 0), np.zeros((2, 3)), gamma=0.1)
    assert r == {"0.1m_10deg": 0.5, "0.2m_15deg": 0.5, "0.3m_20deg": 0.5}


def test_chordal_mean_and_point_errors():
    R = rz([-20, 20])
    assert np.allclose(chordal_mean(R), np.eye(3), atol=1e-12)
    R3 = rz([10, 10, 10])
    assert np.allclose(chordal_mean(R3), R3[0])
    # Opposite headings average to a degenerate matrix; the projection must still be a rotation.
    M = chordal_mean(rz([0, 180]))
    assert np.allclose(M.T @ M, np.eye(3), atol=1e-9) and np.linalg.det(M) == pytest.approx(1)
    t = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    t_err, r_err = metrics.point_errors(rz([0, 30]), t, rz(15)[0], np.array([1.0, 0.0, 0.0]))
    assert t_err == pytest.approx(0.0, abs=1e-12) and r_err == pytest.approx(0.0, abs=1e-5)


def samples_at(counts, xs, n_far=0):
    """counts[i] samples at x = xs[i] (identity rotation), plus n_far samples far from everything."""
    t = np.concatenate([np.tile([x, 0.0, 0.0], (c, 1)) for c, x in zip(counts, xs, strict=True)]
                       + [np.tile([50.0, 0, 0], (n_far, 1))])
    return np.repeat(np.eye(3)[None], len(t), 0), t


def test_mode_coverage_needs_a_quarter_of_the_fair_share():
    modes = np.stack([pose(0.0), pose(3.0)])
    R, t = samples_at([100], [0.0])
    assert metrics.mode_scores(R, t, modes) == (0.5, 1.0)
    R, t = samples_at([50, 50], [0.1, 2.9])
    assert metrics.mode_scores(R, t, modes) == (1.0, 1.0)
    # fair share n/K = 50, a quarter of it 12.5: 13 samples cover the mode, 12 do not
    assert metrics.mode_scores(*samples_at([87, 13], [0.0, 3.0]), modes)[0] == 1.0
    assert metrics.mode_scores(*samples_at([88, 12], [0.0, 3.0]), modes)[0] == 0.5


def test_mode_precision_counts_samples_near_some_mode():
    modes = np.stack([pose(0.0), pose(3.0)])
    R, t = samples_at([30, 30], [0.0, 3.0], n_far=40)
    assert metrics.mode_scores(R, t, modes) == (1.0, 0.6)
    R, t = samples_at([100], [1.5])  # all samples half-way between the modes
    assert metrics.mode_scores(R, t, modes) == (0.0, 0.0)


def test_mode_needs_the_rotation_too():
    modes = np.stack([pose(0.0, 0.0), pose(0.0, 180.0)])  # same place, opposite headings
    t = np.zeros((100, 3))
    R = rz(np.r_[np.zeros(50), np.full(50, 25.0)])  # half the samples 25 deg off the first mode
    assert metrics.mode_scores(R, t, modes) == (0.5, 0.5)
    R = rz(np.r_[np.zeros(50), np.full(50, 175.0)])
    assert metrics.mode_scores(R, t, modes) == (1.0, 1.0)


def test_mode_scores_reject_bad_modes():
    with pytest.raises(ValueError, match="K, 4, 4"):
        metrics.mode_scores(np.eye(3)[None], np.zeros((1, 3)), np.zeros((0, 4, 4)))
