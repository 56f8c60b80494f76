import math

import numpy as np
import pytest

from filter import draw_from_samples, kde_likelihood
from filter.measurement import top_mode_share

from .oracle import oracle_samples, pose

H, S_DEG, EPS = 0.15, 8.0, 0.05


def _naive_log_l(R, t, sR, st, n_ref):
    """The same normalised likelihood computed pair by pair in float64 (no tricks)."""
    s = math.radians(S_DEG)

    def p(Rq, tq):
        d2 = ((tq[:, None, :] - st[None]) ** 2).sum(-1)
        cos = (np.einsum("qij,mij->qm", Rq, sR) - 1) / 2
        return np.exp(-d2 / (2 * H * H) - (1 - cos) / (s * s)).mean(axis=1)

    p_bar = p(sR[:n_ref], st[:n_ref]).mean()
    return np.log((1 - EPS) * p(R, t) / p_bar + EPS)


def _kde(R, t, sR, st, **kw):
    kw = {"max_samples": None, "n_reference": 64, "n_threads": 1, **kw}
    return kde_likelihood(R, t, sR, st, bandwidth_trans_m=H, bandwidth_rot_deg=S_DEG, outlier_weight=EPS,
                          rng=np.random.default_rng(0), **kw)


def test_matches_naive_pairwise_computation():
    rng = np.random.default_rng(0)
    modes = np.array([pose(0.0, 0.0, 0.3), pose(1.2, 0.4, 2.0), pose(5.0, 3.0, -1.0)])
    sR, st = oracle_samples(modes, 300, rng, sigma_t=0.1, sigma_rot_deg=6.0)
    R, t = draw_from_samples(sR, st, 400, rng, 0.2, 10.0)
    out = _kde(R, t, sR, st)
    assert out.n_samples == 300
    np.testing.assert_allclose(out.log_l_N, _naive_log_l(R, t, sR, st, 64), atol=2e-3)
    two = _kde(R, t, sR, st, n_threads=2)
    np.testing.assert_allclose(two.log_l_N, out.log_l_N, rtol=1e-6)


@pytest.mark.parametrize("k", [1, 3, 9])
def test_normalised_likelihood_is_about_one_on_a_mode_whatever_the_number_of_modes(k):
    rng = np.random.default_rng(k)
    modes = np.array([pose(1.5 * i, 0.5 * (i % 2), 0.4 * i) for i in range(k)])
    sR, st = oracle_samples(modes, 1000, rng)
    R, t = oracle_samples(modes[:1], 500, rng)  # the particles sit on ONE of the k modes
    l = np.exp(_kde(R, t, sR, st, max_samples=256, n_reference=128).log_l_N)
    assert 0.75 < l.mean() < 1.3


def test_far_particles_get_exactly_the_floor():
    rng = np.random.default_rng(1)
    sR, st = oracle_samples(pose(0.0, 0.0, 0.0)[None], 200, rng)
    R, t = oracle_samples(pose(1000.0, 0.0, 0.0)[None], 100, rng)
    log_l = _kde(R, t, sR, st).log_l_N
    assert np.all(np.isfinite(log_l))
    np.testing.assert_allclose(log_l, math.log(EPS))


def test_subsampling_caps_the_samples():
    rng = np.random.default_rng(2)
    sR, st = oracle_samples(pose(0.0, 0.0, 0.0)[None], 1000, rng)
    R, t = oracle_samples(pose(0.0, 0.0, 0.0)[None], 50, rng)
    out = _kde(R, t, sR, st, max_samples=100)
    assert out.n_samples == 100
    full = _kde(R, t, sR, st)
    # Same density up to Monte-Carlo noise.
    assert abs(np.exp(out.log_l_N).mean() - np.exp(full.log_l_N).mean()) < 0.25


def _naive_mode_balanced(R, t, sR, st, label, alpha, min_fraction):
    """_mode_balanced pair by pair in float64, from known mode labels."""
    s = math.radians(S_DEG)

    def p(Rq, tq, Rm, tm):
        d2 = ((tq[:, None, :] - tm[None]) ** 2).sum(-1)
        cos = (np.einsum("qij,mij->qm", Rq, Rm) - 1) / 2
        return np.exp(-d2 / (2 * H * H) - (1 - cos) / (s * s)).sum(axis=1)

    K = label.max() + 1
    share = np.bincount(label) / len(label)
    best = np.zeros(len(R))
    for k in range(K):
        m = label == k
        n_ref = min(m.sum(), max(16, math.ceil(64 * share[k])))  # p_bar_k at the mode's first samples
        p_bar = p(sR[m][:n_ref], st[m][:n_ref], sR[m], st[m]).mean()
        c = (share[k] / share.max()) ** alpha * min(1.0, share[k] / min_fraction)
        best = np.maximum(best, c * p(R, t, sR[m], st[m]) / p_bar)
    return np.log((1 - EPS) * best + EPS)


def _two_mode_samples(share_a, n=400, seed=0):
    rng = np.random.default_rng(seed)
    A, B = pose(0.0, 0.0, 0.3), pose(2.0, 1.0, 2.5)
    k = int(round(share_a * n))
    Ra, ta = oracle_samples(A[None], k, rng, sigma_t=0.05, sigma_rot_deg=3.0)
    Rb, tb = oracle_samples(B[None], n - k, rng, sigma_t=0.05, sigma_rot_deg=3.0)
    label = np.r_[np.zeros(k, int), np.ones(n - k, int)]
    return np.concatenate([Ra, Rb]), np.concatenate([ta, tb]), label, np.stack([A, B])


@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_mode_balanced_likelihood_matches_naive_computation(alpha):
    sR, st, label, modes = _two_mode_samples(0.8)
    rng = np.random.default_rng(1)
    R, t = draw_from_samples(sR, st, 300, rng, 0.2, 10.0)
    out = _kde(R, t, sR, st, mode_weight_power=alpha)
    np.testing.assert_allclose(out.log_l_N, _naive_mode_balanced(R, t, sR, st, label, alpha, 0.05), atol=2e-3)


def test_mode_balancing_undoes_the_networks_share_of_each_mode():
    sR, st, _, modes = _two_mode_samples(0.8)
    R, t = modes[:, :3, :3], modes[:, :3, 3]
    plain = np.exp(_kde(R, t, sR, st).log_l_N)
    assert plain[0] / plain[1] > 3.0  # the plain KDE: 80 % against 20 % of the samples
    flat = np.exp(_kde(R, t, sR, st, mode_weight_power=0.0).log_l_N)
    assert flat[0] / flat[1] == pytest.approx(1.0, abs=0.1)
    half = np.exp(_kde(R, t, sR, st, mode_weight_power=0.5).log_l_N)
    assert half[0] / half[1] == pytest.approx(2.0, rel=0.15)  # sqrt(0.8 / 0.2)


def test_mode_balancing_leaves_a_single_mode_alone_and_discounts_stray_samples():
    sR, st, _, modes = _two_mode_samples(1.0)
    rng = np.random.default_rng(2)
    R, t = draw_from_samples(sR, st, 200, rng, 0.2, 10.0)
    np.testing.assert_array_equal(_kde(R, t, sR, st, mode_weight_power=0.0).log_l_N, _kde(R, t, sR, st).log_l_N)
    sR, st, _, modes = _two_mode_samples(0.99)  # 4 stray samples at B: 1 % of the samples, under the 5 %
    flat = np.exp(_kde(modes[:, :3, :3], modes[:, :3, 3], sR, st, mode_weight_power=0.0).log_l_N)
    assert flat[1] < 0.3 * flat[0]


def test_pruned_mode_balanced_pass_equals_the_dense_one(monkeypatch):
    """Pass 2 skips particle-mode pairs beyond reach (measurement._PRUNE_LOG_K); with pruning switched off
    (an infinite reach) every pair is summed, and the likelihoods agree far below the floor."""
    import filter.measurement as fm

    sR, st, label, modes = _two_mode_samples(0.6, n=300, seed=3)
    rng = np.random.default_rng(4)
    R, t = draw_from_samples(sR, st, 400, rng, 0.3, 10.0)
    pruned = _kde(R, t, sR, st, mode_weight_power=0.25).log_l_N
    monkeypatch.setattr(fm, "_PRUNE_LOG_K", np.inf)
    dense = _kde(R, t, sR, st, mode_weight_power=0.25).log_l_N
    np.testing.assert_allclose(pruned, dense, atol=1e-5)


@pytest.mark.parametrize("alpha", [0.25, 1.0])
def test_an_ambiguous_frame_has_its_own_floor(alpha):
    """ambiguous_outlier_weight: the floor of a frame whose largest mode holds under ambiguous_top_share."""
    rng = np.random.default_rng(2)
    two = np.array([pose(0.0, 0.0, 0.0), pose(1.2, 0.0, 0.0)])
    far_R, far_t = oracle_samples(pose(1000.0, 0.0, 0.0)[None], 50, rng)
    ambiguous, unique = oracle_samples(two, 400, rng), oracle_samples(two[:1], 400, rng)
    kw = dict(mode_weight_power=alpha, ambiguous_outlier_weight=0.6, ambiguous_top_share=0.9)
    out = _kde(far_R, far_t, *ambiguous, **kw)
    assert out.outlier_weight == 0.6 and 0.3 < top_mode_share(*ambiguous, 0.3, 30.0) < 0.7
    np.testing.assert_allclose(out.log_l_N, math.log(0.6))
    out = _kde(far_R, far_t, *unique, **kw)
    assert out.outlier_weight == EPS and top_mode_share(*unique, 0.3, 30.0) == 1.0
    np.testing.assert_allclose(out.log_l_N, math.log(EPS))
    # The same likelihood with the usual floor, for a lost signal that must not change with the ambiguity.
    R, t = draw_from_samples(*ambiguous, 200, rng, 0.3, 10.0)
    np.testing.assert_allclose(_kde(R, t, *ambiguous, **kw).log_l_base_N,
                               _kde(R, t, *ambiguous, mode_weight_power=alpha).log_l_N, atol=1e-6)
    # Near the samples of a frame that names one place, nothing changes.
    R, t = draw_from_samples(*unique, 200, rng, 0.2, 10.0)
    np.testing.assert_array_equal(_kde(R, t, *unique, **kw).log_l_N,
                                  _kde(R, t, *unique, mode_weight_power=alpha).log_l_N)
