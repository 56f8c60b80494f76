import numpy as np

from reloc.evaluation.trajectory import first_stable, pose_errors, sequence_metrics


def test_first_stable_needs_hold_consecutive_frames():
    ok = np.array([0, 1, 1, 0, 1, 1, 1, 1, 0], bool)
    assert first_stable(ok, 0, 3) == 4
    assert first_stable(ok, 0, 5) is None
    assert first_stable(ok, 5, 3) == 5


def test_sequence_metrics_convergence_recovery_and_ate():
    n = 100
    t = np.full(n, 1.0)
    r = np.zeros(n)
    t[10:50] = 0.1  # converged at 10
    t[50:60] = 2.0  # kidnapped at 50, lost
    t[60:] = 0.2  # recovered at 60
    m = sequence_metrics(t, r, [50], hold=20)
    assert m["converged_frame"] == 10
    assert m["recovered_frames"] == [60] and m["recovery_frames"] == [10]
    expected = np.sqrt(np.mean(np.r_[np.full(40, 0.1), np.full(40, 0.2)] ** 2))
    assert np.isclose(m["ate_rmse_m"], expected) and m["ate_frames"] == 80
    assert np.isclose(m["localized_fraction"], 80 / 100)


def test_never_converging_run():
    m = sequence_metrics(np.full(30, 5.0), np.zeros(30), [10])
    assert m["converged_frame"] is None and m["recovery_frames"] == [None] and m["ate_rmse_m"] is None


def test_pose_errors_geodesic():
    T = np.tile(np.eye(4), (2, 1, 1))
    G = T.copy()
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    G[1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    G[1, :3, 3] = [3, 4, 0]
    t_err, r_err = pose_errors(T, G)
    assert np.allclose(t_err, [0, 5]) and np.allclose(r_err, [0, 30])
