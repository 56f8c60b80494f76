"""The compiled kernels (filter/kernels.py) against the numpy formulations they replace."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import filter.estimate as est
from filter import kernels
from filter.measurement import _features
from filter.motion import MotionNoise, predict, predict_numpy


def _poses(n, seed):
    rng = np.random.default_rng(seed)
    return Rotation.random(n, random_state=seed).as_matrix(), rng.normal(0.0, 2.0, (n, 3))


@pytest.mark.parametrize("odometry", [True, False])
@pytest.mark.parametrize("floor_rot_deg", [0.0, 0.5, 40.0])  # 0: every angle takes the Taylor branch
def test_predict_matches_numpy(odometry, floor_rot_deg):
    R, t = _poses(500, 1)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
    T[:3, 3] = (0.3, -0.1, 0.2)
    noise = MotionNoise(floor_rot_deg=floor_rot_deg, alpha1=0.0 if floor_rot_deg == 0 else 0.05,
                        alpha2=0.0 if floor_rot_deg == 0 else 0.02, no_odometry_rot_deg=floor_rot_deg)
    a = predict(R, t, T if odometry else None, noise, np.random.default_rng(5))
    b = predict_numpy(R, t, T if odometry else None, noise, np.random.default_rng(5))
    np.testing.assert_allclose(a[0], b[0], atol=1e-14)
    np.testing.assert_allclose(a[1], b[1], atol=1e-13)


def test_rotation_errors_match_numpy():
    R, _ = _poses(300, 2)
    R[5] *= 1.01  # not orthonormal
    R[7] = -R[7]  # a reflection
    err, det = kernels.rotation_errors(R)
    gram = np.einsum("nji,njk->nik", R, R) - np.eye(3)
    np.testing.assert_allclose(err, np.abs(gram).reshape(len(R), 9).max(1), atol=1e-15)
    np.testing.assert_allclose(det, np.linalg.det(R), atol=1e-14)


def test_rotation_groups_match_numpy():
    rng = np.random.default_rng(3)
    base = Rotation.from_euler("z", [[0], [90], [180]], degrees=True).as_matrix()
    R = np.concatenate([b @ Rotation.from_rotvec(rng.normal(0, 0.1, (200, 3))).as_matrix() for b in base]
                       + [Rotation.random(100, random_state=3).as_matrix()])
    w = rng.random(len(R))
    w /= w.sum()
    for max_groups in (2, 8):
        np.testing.assert_array_equal(est.rotation_groups(R, w, 30.0, max_groups),
                                      est.rotation_groups_numpy(R, w, 30.0, max_groups))


def test_grid_components_match_numpy():
    rng = np.random.default_rng(4)
    t = np.concatenate([rng.normal(0, 0.4, (300, 3)), rng.normal(3, 0.2, (200, 3)), rng.uniform(-5, 5, (50, 3))])
    g = rng.integers(0, 3, len(t))
    w = rng.random(len(t))
    w /= w.sum()
    for mcw in (0.0, 2e-3, 1.0):  # 1.0: no cell is heavy enough, every occupied cell counts
        ok, label = kernels.grid_components(t, 0.3, w, mcw, g, est._HALF_NEIGHBOURS, est._DENSE_GRID_MAX)
        assert ok
        np.testing.assert_array_equal(label, est.translation_components_numpy(t, 0.3, w, mcw, g))
    ok, _ = kernels.grid_components(t, 0.3, w, 0.0, g, est._HALF_NEIGHBOURS, 10)
    assert not ok  # too many cells: the caller falls back to sorted keys


def test_cluster_moments_match_numpy():
    R, t = _poses(400, 5)
    rng = np.random.default_rng(5)
    label = rng.integers(-1, 4, len(t))
    w = rng.random(len(t))
    W, count, mu, cov, M = kernels.cluster_moments(label, w, t, R, 4)
    for k in range(4):
        m = label == k
        wk = w[m] / w[m].sum()
        assert W[k] == pytest.approx(w[m].sum()) and count[k] == m.sum()
        np.testing.assert_allclose(mu[k], wk @ t[m], atol=1e-12)
        d = t[m] - wk @ t[m]
        np.testing.assert_allclose(cov[k], (wk[:, None] * d).T @ d, atol=1e-12)
        np.testing.assert_allclose(M[k], np.einsum("n,nij->ij", wk, R[m]), atol=1e-12)


@pytest.mark.parametrize("query", [True, False])
def test_kde_features_match_numpy(query):
    R, t = _poses(100, 6)
    centre = t.mean(0)
    F = np.empty((100, 14), dtype=np.float32)
    kernels.kde_features(R, t, centre, 0.15, math.radians(8.0), query, F, 0)
    np.testing.assert_allclose(F, _features(R, t, centre, 0.15, math.radians(8.0), query), rtol=1e-6)


def test_rows_within_reach_match_numpy():
    rng = np.random.default_rng(7)
    Q = rng.normal(0.0, 10.0, (500, 14)).astype(np.float32)
    lo, hi = np.array([-2.0, 1.0, -1.0], np.float32), np.array([3.0, 4.0, 0.5], np.float32)
    d = np.maximum(lo - Q[:, :3], 0.0) + np.maximum(Q[:, :3] - hi, 0.0)
    expected = np.flatnonzero((d.astype(float) ** 2).sum(axis=1) < 32.0)
    assert 0 < len(expected) < 500  # some rows in reach, some not: the test can tell
    idx, rows = kernels.rows_within_reach(Q, lo, hi, 32.0)
    np.testing.assert_array_equal(idx, expected)
    np.testing.assert_array_equal(rows, Q[expected])


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.SFC64])
def test_tangent_noise_draws_numpys_normals_in_numpys_order(bit_generator):
    a, b = np.random.Generator(bit_generator(3)), np.random.Generator(bit_generator(3))
    xi = kernels.tangent_noise(a, 50, 0.1, 0.02)
    want = b.standard_normal((6, 50))
    want[:3] *= 0.1
    want[3:] *= 0.02
    np.testing.assert_array_equal(xi, want)
    assert a.random() == b.random()  # both generators advanced alike
