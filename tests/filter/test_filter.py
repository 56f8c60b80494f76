import math

import numpy as np
import pytest

from filter import FilterConfig, FilterError, ParticleFilter, uniform_poses

from .oracle import oracle_samples, pose, unicycle_increment

MODE = pose(1.0, 2.0, 0.5)


def _filter(**kw) -> tuple[ParticleFilter, np.random.Generator]:
    rng = np.random.default_rng(0)
    pf = ParticleFilter(FilterConfig(n_particles=500, **kw), np.random.default_rng(0))
    pf.initialize(*oracle_samples(MODE[None], 200, rng))
    return pf, rng


def _finite(result) -> bool:
    values = [result.ess, result.estimate.weight, *result.estimate.T_world_cam.ravel(),
              *result.estimate.cov_t_33.ravel()]
    values += [v for v in (result.w_fast, result.w_slow, result.mean_likelihood) if v is not None]
    return all(math.isfinite(v) for v in values)


def test_step_before_initialize_raises():
    pf = ParticleFilter(FilterConfig(n_particles=10), np.random.default_rng(0))
    R, t = oracle_samples(MODE[None], 5, np.random.default_rng(0))
    with pytest.raises(FilterError, match="initialize"):
        pf.step(None, R, t)


def test_samples_far_from_every_particle_leave_the_belief_unchanged():
    pf, rng = _filter()
    before = pf.particles
    far = oracle_samples(pose(1000.0, -500.0, 0.0)[None], 300, rng)
    r = pf.step(np.eye(4), *far)
    assert _finite(r)
    w = pf.weights()
    np.testing.assert_allclose(w, np.full(500, 1 / 500), rtol=1e-9)  # every l is the floor: no change
    cfg = FilterConfig()
    assert r.mean_likelihood == pytest.approx(cfg.outlier_weight ** cfg.likelihood_power)  # the floor
    assert np.linalg.norm(r.estimate.T_world_cam[:3, 3] - before.t_N3.mean(axis=0)) < 0.05


def test_nan_rows_are_dropped_and_all_nan_skips_the_update():
    pf, rng = _filter(kde_max_samples=None)
    R, t = oracle_samples(MODE[None], 100, rng)
    t[:10] = np.nan
    R[10, 0, 0] = np.inf
    r = pf.step(np.eye(4), R, t)
    assert r.n_samples_used == 89 and _finite(r)
    w_before = pf.weights()
    R[:] = np.nan
    r = pf.step(None, R, t)
    assert r.n_samples_used == 0 and r.mean_likelihood is None and _finite(r)
    np.testing.assert_allclose(pf.weights(), w_before)  # no measurement: weights untouched
    r = pf.step(None, np.zeros((0, 3, 3)), np.zeros((0, 3)))  # empty sample set: the same
    assert r.n_samples_used == 0 and _finite(r)
    one = oracle_samples(MODE[None], 1, rng)  # a single sample is a valid (if weak) measurement
    r = pf.step(None, *one, *one)
    assert r.n_samples_used == 1 and _finite(r) and r.mean_likelihood > 0


def test_garbage_inputs_raise_filter_error():
    pf, rng = _filter()
    R, t = oracle_samples(MODE[None], 20, rng)
    with pytest.raises(FilterError, match=r"meas_R_M33: expected shape \(M, 3, 3\)"):
        pf.step(None, R[:, :2], t)
    with pytest.raises(FilterError, match="meas_t_M3"):
        pf.step(None, R, t[:5])
    bad = R.copy()
    bad[3] *= 2.0
    with pytest.raises(FilterError, match=r"meas_R_M33\[3\].*not a rotation"):
        pf.step(None, bad, t)
    mirror = R.copy()
    mirror[4, :, 2] *= -1
    with pytest.raises(FilterError, match=r"meas_R_M33\[4\]"):
        pf.step(None, mirror, t)
    with pytest.raises(FilterError, match="T_prev_cur"):
        pf.step(np.full((4, 4), np.nan), R, t)
    with pytest.raises(FilterError, match="proposal"):
        pf.step(None, R, t, R, None)
    with pytest.raises(FilterError, match="no valid sample"):
        pf.initialize(np.full((3, 3, 3), np.nan), np.zeros((3, 3)))


@pytest.mark.parametrize("field, value", [("n_particles", 0), ("outlier_weight", 0.0), ("outlier_weight", 1.0),
                                          ("injection", "sometimes"), ("resample_method", "magic"),
                                          ("alpha_fast", 0.0), ("likelihood_power", 1.5),
                                          ("bandwidth_rot_deg", -1.0), ("max_injection", 2.0),
                                          ("injection_min_top_share", 1.5)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(FilterError, match=f"FilterConfig.{field}"):
        FilterConfig(**{field: value})


def test_particles_are_a_copy_and_weights_normalised():
    pf, rng = _filter()
    r = pf.step(unicycle_increment(0.5, 0.2, 0.1), *oracle_samples(MODE[None], 100, rng))
    ps = pf.particles
    ps.t_N3[:] = 0.0
    assert not np.allclose(pf.particles.t_N3, 0.0)
    assert pf.weights().sum() == pytest.approx(1.0)
    assert ps.poses_N44().shape == (500, 4, 4) and len(ps) == 500
    assert r.estimate is r.hypotheses[0] and r.n_hypotheses >= 1


def test_proposal_injection_replaces_particles_from_the_proposal():
    pf, rng = _filter(injection="constant", constant_injection=0.2, seed_spread_scale=0.0)
    far = pose(50.0, 0.0, 0.0)
    prop = oracle_samples(far[None], 50, rng, sigma_t=0.0, sigma_rot_deg=0.0)
    r = pf.step(None, *oracle_samples(MODE[None], 100, rng), *prop)
    assert r.n_injected == 100 and r.resampled
    near_far = np.linalg.norm(pf.particles.t_N3 - far[:3, 3], axis=1) < 1e-9
    assert near_far.sum() == 100


def test_uniform_poses():
    rng = np.random.default_rng(0)
    lo, hi = np.array([0.0, 0.0, 1.5]), np.array([4.8, 3.6, 1.5])
    R, t = uniform_poses(4000, rng, lo, hi)
    assert R.shape == (4000, 3, 3) and t.shape == (4000, 3)
    assert np.all(t >= lo) and np.all(t <= hi) and np.all(t[:, 2] == 1.5)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, 1.0], (4000, 1)), atol=1e-12)  # yaw about world z
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    assert np.histogram(yaw, bins=8, range=(-np.pi, np.pi))[0].min() > 400  # uniform heading
    base = pose(0, 0, 0.0)[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # a camera looking down
    R, _ = uniform_poses(10, rng, lo, hi, R_base_33=base)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, -1.0], (10, 1)), atol=1e-12)
    R, _ = uniform_poses(2000, rng, lo, hi, rotation="full")
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    assert abs(R[:, 2, 2].mean()) < 0.05  # the camera axis points anywhere
    with pytest.raises(FilterError):
        uniform_poses(3, rng, hi, lo)
    with pytest.raises(FilterError):
        uniform_poses(3, rng, lo, hi, rotation="pitch")


def test_config_from_a_plain_dict():
    cfg = FilterConfig(**{"n_particles": 100, "motion": {"alpha1": 0.1, "floor_trans_m": 0.0}})
    assert cfg.motion.alpha1 == 0.1 and cfg.motion.floor_trans_m == 0.0 and cfg.motion.alpha3 == 0.05


def test_filterpy_backend_runs_the_same_filter():
    runs = []
    for backend in ("numpy", "filterpy"):
        rng = np.random.default_rng(1)
        pf = ParticleFilter(FilterConfig(n_particles=300, resample_backend=backend, resample_method="stratified"),
                            np.random.default_rng(0))
        pf.initialize(*oracle_samples(MODE[None], 100, rng))
        resampled = 0
        for _ in range(6):
            R, t = oracle_samples(MODE[None], 100, rng, sigma_t=0.01)
            resampled += pf.step(unicycle_increment(0.3, 0.1, 0.1), R, t, R, t).resampled
        assert resampled >= 1
        runs.append(pf.particles)
    np.testing.assert_array_equal(runs[0].t_N3, runs[1].t_N3)


def test_step_restores_the_blas_thread_count():
    tp = pytest.importorskip("threadpoolctl")

    def openblas_threads():
        return [i["num_threads"] for i in tp.threadpool_info() if i["internal_api"] == "openblas"]

    before = openblas_threads()
    pf, rng = _filter(blas_threads=1)
    pf.step(None, *oracle_samples(MODE[None], 50, rng))
    assert openblas_threads() == before


def _switch_frame(persistence: float) -> int | None:
    """First frame whose estimate sits at B, when the evidence drifts slowly from A (first) towards B."""
    A, B = pose(1.0, 2.0, 0.5), pose(3.0, 0.5, 2.0)
    rng = np.random.default_rng(5)
    # The plain KDE (mode_weight_power 1): the test is about the sample shares moving the weights.
    pf = ParticleFilter(FilterConfig(n_particles=1000, estimate_persistence=persistence, injection="none",
                                     mode_weight_power=1.0), np.random.default_rng(0))
    pf.initialize(*oracle_samples(np.stack([A, B]), 400, rng))
    for i in range(60):
        share_a = 0.7 if i < 3 else 0.45  # A leads for three frames, then B is a little better supported
        k = int(round(share_a * 400))
        Ra, ta = oracle_samples(A[None], k, rng)
        Rb, tb = oracle_samples(B[None], 400 - k, rng)
        r = pf.step(np.eye(4), np.concatenate([Ra, Rb]), np.concatenate([ta, tb]))
        at_b = np.linalg.norm(r.estimate.T_world_cam[:3, 3] - B[:3, 3]) < 0.3
        if i < 3:
            assert not at_b
        elif at_b:
            return i
    return None


def test_the_estimate_keeps_its_hypothesis_until_another_clearly_outweighs_it():
    jumpy, persistent = _switch_frame(0.0), _switch_frame(0.5)
    assert jumpy is not None and persistent is not None  # both end up at B, the better supported mode ...
    assert persistent >= jumpy + 8  # ... the persistent one only once B weighs twice as much as A (19 vs 32)


def test_injection_waits_for_an_unambiguous_frame():
    """injection_min_top_share: no particles from a frame whose samples split between look-alike modes."""
    rng = np.random.default_rng(5)
    two = np.array([pose(40.0, 0.0, 0.0), pose(41.2, 0.0, 0.0)])
    kw = dict(injection="constant", constant_injection=0.2, injection_min_top_share=0.8)
    pf, _ = _filter(**kw)
    r = pf.step(None, *oracle_samples(MODE[None], 100, rng), *oracle_samples(two, 300, rng))
    assert r.n_injected == 0 and r.injection_held_back  # the largest mode holds about half of the samples
    r = pf.step(None, *oracle_samples(MODE[None], 100, rng), *oracle_samples(two[:1], 300, rng))
    assert r.n_injected == 100 and not r.injection_held_back  # one mode: the frame names its place
    off, _ = _filter(**{**kw, "injection_min_top_share": 0.0})
    r = off.step(None, *oracle_samples(MODE[None], 100, rng), *oracle_samples(two, 300, rng))
    assert r.n_injected == 100  # the book's rule injects from every frame


def _after_landmark_views_of_the_true_place(**kw) -> tuple[bool, bool]:
    """The belief starts on a look-alike copy C of the true place A. Every fourth frame is a landmark view whose
    samples name A; the three frames between are ambiguous views whose samples find C and another copy D but
    miss A (as a learned posterior misses about half the modes of such views). Is the estimate at C, at A?"""
    A, C, D = pose(0.0, 0.0, 0.0), pose(1.2, 0.0, 0.0), pose(0.0, 1.2, 0.0)
    rng = np.random.default_rng(3)
    pf = ParticleFilter(FilterConfig(n_particles=1000, **kw), np.random.default_rng(0))
    pf.initialize(*oracle_samples(C[None], 400, rng))
    for i in range(80):
        S = oracle_samples(A[None], 400, rng) if i % 4 == 3 else oracle_samples(np.stack([C, D]), 400, rng)
        r = pf.step(np.eye(4), *S, *S)
    t = r.estimate.T_world_cam[:3, 3]
    return bool(np.linalg.norm(t - C[:3, 3]) < 0.3), bool(np.linalg.norm(t - A[:3, 3]) < 0.3)


def test_landmark_views_move_the_belief_off_a_copy_the_ambiguous_views_cannot_hold():
    # One floor for every frame: the three ambiguous frames outvote each landmark frame.
    assert _after_landmark_views_of_the_true_place() == (True, False)
    assert _after_landmark_views_of_the_true_place(ambiguous_outlier_weight=0.8) == (False, True)


@pytest.mark.parametrize("base, floor", [(True, 0.2), (False, 0.8)])
def test_the_lost_signal_reads_an_ambiguous_frame_with_the_usual_floor(base, floor):
    """A kidnapping into a region of look-alike views must still drop Augmented MCL's averages."""
    rng = np.random.default_rng(4)
    far = np.array([pose(40.0, 0.0, 0.0), pose(41.2, 0.0, 0.0)])
    pf, _ = _filter(ambiguous_outlier_weight=0.8, ambiguous_lost_signal_base=base)
    r = pf.step(None, *oracle_samples(far, 300, rng))  # every particle far from the samples of both modes
    assert r.outlier_weight == 0.8
    assert r.mean_likelihood == pytest.approx(floor ** FilterConfig().likelihood_power)


def test_a_lost_filter_reads_ambiguous_frames_at_full_strength():
    """ambiguous_floor_max_lost: the ambiguous floor only while Augmented MCL does not say lost."""
    rng = np.random.default_rng(6)
    far = np.array([pose(40.0, 0.0, 0.0), pose(41.2, 0.0, 0.0)])
    pf, _ = _filter(ambiguous_outlier_weight=0.8, ambiguous_floor_max_lost=0.05)
    assert pf.step(None, *oracle_samples(MODE[None], 300, rng)).outlier_weight == 0.2  # names one place
    r = pf.step(None, *oracle_samples(far, 300, rng))  # ambiguous, all far: the lost signal drops ...
    assert r.outlier_weight == 0.8 and 1 - r.w_fast / r.w_slow > 0.05
    assert pf.step(None, *oracle_samples(far, 300, rng)).outlier_weight == 0.2  # ... so the next reads in full
