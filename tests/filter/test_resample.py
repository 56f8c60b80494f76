import numpy as np
import pytest
from filterpy.monte_carlo import resampling as fp

from filter import FilterError, resample_indexes
from filter.resample import METHODS, _filterpy_call

N = 500


def _weights(rng, n=N):
    w = rng.gamma(0.3, size=n)  # skewed: many particles with N w > 1 and many with N w << 1
    return w / w.sum()


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("backend", ["numpy", "filterpy"])
def test_count_and_range(method, backend):
    rng = np.random.default_rng(0)
    for w in (_weights(rng), np.eye(N)[3], np.full(N, 1.0 / N), np.r_[1e-300 * np.ones(N - 1), 1.0]):
        idx = resample_indexes(w, rng, method, backend)
        assert idx.shape == (N,)
        assert idx.min() >= 0 and idx.max() < N
    assert np.all(resample_indexes(np.eye(N)[3], rng, method, backend) == 3)


@pytest.mark.parametrize("method", ["systematic", "stratified", "multinomial"])
def test_numpy_backend_draws_exactly_what_filterpy_draws(method):
    w = _weights(np.random.default_rng(1))
    for seed in range(5):
        a = resample_indexes(w, np.random.default_rng(seed), method, "numpy")
        b = resample_indexes(w, np.random.default_rng(seed), method, "filterpy")
        np.testing.assert_array_equal(a, b)


def test_filterpy_backend_leaves_the_global_rng_alone():
    before = np.random.get_state()[1].copy()
    saved = fp.random
    resample_indexes(_weights(np.random.default_rng(2)), np.random.default_rng(0), "stratified", "filterpy")
    np.testing.assert_array_equal(np.random.get_state()[1], before)
    assert fp.random is saved


@pytest.mark.parametrize("method", METHODS)
def test_unbiased_expected_counts(method):
    rng = np.random.default_rng(3)
    w = _weights(np.random.default_rng(4))
    trials = 400
    counts = np.zeros(N)
    for _ in range(trials):
        counts += np.bincount(resample_indexes(w, rng, method), minlength=N)
    mean = counts / trials
    # Each count has variance at most N w (1 - w) (multinomial); allow 5 standard errors.
    tol = 5 * np.sqrt(np.maximum(N * w * (1 - w), 1e-3) / trials) + 1e-9
    assert np.all(np.abs(mean - N * w) < tol), np.abs(mean - N * w).max()


@pytest.mark.parametrize("method", METHODS)
def test_weighted_mean_is_preserved(method):
    rng = np.random.default_rng(5)
    n = 2000
    x = rng.normal(size=n) * 3
    w = _weights(rng, n)
    target = float(w @ x)
    means = [x[resample_indexes(w, rng, method)].mean() for _ in range(20)]
    # Posterior std of x is ~3; the resampled mean of 2000 draws has std <~ 3 / sqrt(2000) = 0.07.
    assert abs(np.mean(means) - target) < 0.05
    assert max(abs(m - target) for m in means) < 0.35


def test_filterpy_residual_is_biased_and_ours_is_not():
    """The filterpy bug https://github.com/rlabbe/filterpy/issues/290
    documents why resample.py has its own residual resampler. If filterpy fixes it,
    this test fails and the wrapper can go."""
    w = np.array([0.55, 0.3, 0.1, 0.05])  # N w = 2.2, 1.2, 0.4, 0.2
    n = len(w)
    rng = np.random.default_rng(6)
    ours = np.zeros(n)
    theirs = np.zeros(n)
    trials = 4000
    for _ in range(trials):
        ours += np.bincount(resample_indexes(w, rng, "residual"), minlength=n)
        theirs += np.bincount(_filterpy_call(fp.residual_resample, w, rng), minlength=n)
    np.testing.assert_allclose(ours / trials, n * w, atol=0.03)
    assert np.abs(theirs / trials - n * w).max() > 0.1


def test_bad_weights_raise():
    rng = np.random.default_rng(0)
    for bad in (np.array([]), np.array([0.5, np.nan]), np.array([-0.1, 1.1]), np.zeros(4)):
        with pytest.raises(FilterError):
            resample_indexes(bad, rng)
    with pytest.raises(FilterError, match="method"):
        resample_indexes(np.ones(3), rng, "bogus")
    with pytest.raises(FilterError, match="backend"):
        resample_indexes(np.ones(3), rng, "systematic", "bogus")
