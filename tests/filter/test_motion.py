import math

import numpy as np
import pytest

from filter import MotionNoise, chordal_mean, make_T, predict, rotation_angle, se3_log

from .oracle import pose

N = 20000


def _inc(dx: float, yaw_deg: float) -> np.ndarray:
    T = pose(dx, 0.0, math.radians(yaw_deg), z=0.0)
    T[1, 3] = 0.3 * dx  # some sideways motion too
    return T


def _local_residuals(R, t, T0, T_inc):
    """xi with T_i = T0 @ T_inc @ exp(xi_i)."""
    T_mean = T0 @ T_inc
    Ti = make_T(R, t)
    D = np.linalg.inv(T_mean) @ Ti
    return se3_log(D[:, :3, :3], D[:, :3, 3])


@pytest.mark.parametrize("dx, yaw_deg", [(0.5, 20.0), (0.05, 2.0)])
def test_mean_matches_increment(dx, yaw_deg):
    rng = np.random.default_rng(0)
    T0 = pose(1.0, -2.0, 0.7)  # the increment is applied in each particle's own frame
    R0 = np.tile(T0[:3, :3], (N, 1, 1))
    t0 = np.tile(T0[:3, 3], (N, 1))
    T_inc = _inc(dx, yaw_deg)
    noise = MotionNoise()
    R, t = predict(R0, t0, T_inc, noise, rng)
    expected = T0 @ T_inc
    s_t, s_r = noise.sigmas(T_inc)
    # Mean position within 4 standard errors (the rotation noise also moves positions only to second order).
    se = s_t / math.sqrt(N)
    assert np.all(np.abs(t.mean(axis=0) - expected[:3, 3]) < 4 * se + 1e-3 * dx)
    assert math.degrees(rotation_angle(chordal_mean(R), expected[:3, :3])) < 4 * math.degrees(s_r) / math.sqrt(N)


def test_noise_has_the_amcl_sigmas():
    rng = np.random.default_rng(1)
    T_inc = _inc(0.5, 20.0)
    noise = MotionNoise(floor_trans_m=0.0, floor_rot_deg=0.0)
    R, t = predict(np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)), T_inc, noise, rng)
    xi = _local_residuals(R, t, np.eye(4), T_inc)
    d = np.linalg.norm(T_inc[:3, 3])
    theta = math.radians(20.0)
    expected_rot = noise.alpha1 * theta + noise.alpha2 * d
    expected_t = noise.alpha3 * d + noise.alpha4 * theta
    np.testing.assert_allclose(xi[:, 3:].std(axis=0), expected_rot, rtol=0.03)
    np.testing.assert_allclose(xi[:, :3].std(axis=0), expected_t, rtol=0.03)
    assert np.abs(xi.mean(axis=0)).max() < 3 * max(expected_t, expected_rot) / math.sqrt(N) * 2


def test_spread_grows_with_motion_and_floors_diffuse_a_zero_motion():
    noise = MotionNoise()
    spreads = []
    for dx, yaw in [(0.0, 0.0), (0.1, 2.0), (0.5, 10.0), (1.5, 40.0)]:
        rng = np.random.default_rng(2)
        T_inc = _inc(dx, yaw)
        R, t = predict(np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)), T_inc, noise, rng)
        xi = _local_residuals(R, t, np.eye(4), T_inc)
        spreads.append((xi[:, :3].std(), xi[:, 3:].std()))
    trans, rot = zip(*spreads, strict=True)
    assert all(a < b for a, b in zip(trans, trans[1:], strict=False))
    assert all(a < b for a, b in zip(rot, rot[1:], strict=False))
    # Zero motion: exactly the floors.
    assert trans[0] == pytest.approx(noise.floor_trans_m, rel=0.03)
    assert rot[0] == pytest.approx(math.radians(noise.floor_rot_deg), rel=0.03)


def test_no_odometry_is_pure_diffusion():
    rng = np.random.default_rng(3)
    noise = MotionNoise(no_odometry_trans_m=0.1, no_odometry_rot_deg=5.0)
    T0 = pose(2.0, 1.0, 0.3)
    R, t = predict(np.tile(T0[:3, :3], (N, 1, 1)), np.tile(T0[:3, 3], (N, 1)), None, noise, rng)
    xi = _local_residuals(R, t, T0, np.eye(4))
    np.testing.assert_allclose(xi[:, :3].std(axis=0), 0.1, rtol=0.03)
    np.testing.assert_allclose(xi[:, 3:].std(axis=0), math.radians(5.0), rtol=0.03)
    assert np.abs(t.mean(axis=0) - T0[:3, 3]).max() < 0.005


def test_predict_repeats_with_the_same_seed():
    T_inc = _inc(0.3, 5.0)
    R0, t0 = np.tile(np.eye(3), (50, 1, 1)), np.zeros((50, 3))
    a = predict(R0, t0, T_inc, MotionNoise(), np.random.default_rng(7))
    b = predict(R0, t0, T_inc, MotionNoise(), np.random.default_rng(7))
    c = predict(R0, t0, T_inc, MotionNoise(), np.random.default_rng(8))
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[1], c[1])


def test_without_odometry_the_spread_grows_with_the_time_elapsed():
    noise = MotionNoise()
    assert noise.sigmas(None) == (noise.no_odometry_trans_m, math.radians(noise.no_odometry_rot_deg))
    assert noise.sigmas(None, dt_s=0.0) == (0.0, 0.0)  # no time elapsed, no spread
    s1, r1 = noise.sigmas(None, dt_s=1.0)
    s4, r4 = noise.sigmas(None, dt_s=4.0)
    assert s1 == pytest.approx(noise.no_odometry_trans_m_per_sqrt_s)
    assert s4 == pytest.approx(2 * s1) and r4 == pytest.approx(2 * r1)  # a random walk: sigma ~ sqrt(dt)
    # The spread after a gap does not depend on how many frames fell into it: 50 steps of 1/30 s against 5 of
    # 1/3 s, measured on the particles.
    rng = np.random.default_rng(0)
    R, t = np.tile(np.eye(3), (4000, 1, 1)), np.zeros((4000, 3))
    spreads = []
    for steps in (50, 5):
        Rk, tk = R, t
        for _ in range(steps):
            Rk, tk = predict(Rk, tk, None, noise, rng, dt_s=(50 / 30) / steps)
        spreads.append(float(np.std(tk[:, 0])))
    expected = noise.no_odometry_trans_m_per_sqrt_s * math.sqrt(50 / 30)
    assert spreads[0] == pytest.approx(expected, rel=0.1) and spreads[1] == pytest.approx(expected, rel=0.1)
