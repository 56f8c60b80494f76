"""Measurement model: a kernel density estimate of pose samples, evaluated at the particles.

The kernel between a particle (R_i, t_i) and a sample (R_j, t_j) is

    K_ij = exp(-|t_i - t_j|^2 / (2 h^2)) * exp(-|R_i - R_j|_F^2 / (4 s^2))

with h the translation bandwidth (m) and s the rotation bandwidth (rad). The rotation factor uses the
chordal distance: |R_i - R_j|_F^2 = 4 (1 - cos theta_ij) ~ 2 theta^2, so exp(-(1 - cos theta) / s^2) is a
Gaussian of standard deviation s in the geodesic angle for small angles (and the isotropic matrix-Fisher
density for large ones). Chordal is chosen over geodesic because it is linear in vec(R): the whole
N x M matrix of log K is ONE float32 matmul of 14-d stacked features

    log K_ij = q_i . g_j,  q_i = [t_i/h, vec(R_i)/(sqrt(2) s), a_i, 1],  g_j = [t_j/h, vec(R_j)/(sqrt(2) s), 1, b_j]

with a_i = -|t_i|^2/(2h^2) - 3/(4 s^2) (and b_j alike), translations taken relative to the sample mean to
keep the float32 cancellation small (error about 1e-7 (r/h)^2 in log K at distance r from that mean; 4e-3
for r = 20 m, h = 0.1 m). Every K_ij <= 1, so the per-particle sum needs no max-shift: it can only
underflow when every kernel is below exp(-87), far below the outlier floor, which then takes over (log K is
clamped at -80 anyway, see ``_row_sums``).

Normalisation (what makes the likelihood comparable across frames): the KDE value at a particle is divided
by the KDE's mean value at its own samples,

    l_i = (1 - eps) * p(x_i) / p_bar + eps,    p_bar = mean_j p(s_j).

The kernel normalising constants cancel, and l is dimensionless: about 1 for a particle sitting where the
samples are (whatever the number of modes the samples spread over, since p_bar shrinks with them), eps far
from every sample. eps is a mixture with an outlier term whose density is eps * p_bar: the likelihood
ratio between any two particles in one frame is at most about 1/eps, so one bad frame cannot wipe out the
belief, and a frame whose samples are far from every particle leaves the weights unchanged.
The filter weights particles by l^beta (tempering, see ``particle_filter.py``) and uses the prior-weighted
mean of l^beta as its "mean likelihood" for Augmented MCL (about 1 while tracking, eps^beta after a
kidnapping).

Mode balancing (``mode_weight_power`` < 1, the filter's default 0.25): the samples are first clustered into
modes and each mode gets its own KDE and p_bar, weighted by (its share / the largest share) ** alpha; a
particle takes the best of its modes. The network's split of the samples between look-alike modes then moves
the belief much less (see ``_mode_balanced``). It costs one clustering pass of the samples and a per-mode sum
instead of a plain one (a small part of an update).

Speed: with all M = 1000 samples the dense N x M pass (matmul, exp, sum) costs more than the whole 2 ms budget
on the project's 2-core CPU, so at most ``max_samples`` samples (a uniformly random subset, drawn with the
filter's generator) enter the KDE: an unbiased estimate of the same density, just noisier (256 samples, dense:
a fraction of the budget). p_bar is estimated at the first ``n_reference`` of those samples (themselves a random
subset). In the mode-balanced form each mode's samples meet only the particles within reach of them
(``_PRUNE_LOG_K``): with the look-alike modes of an ambiguous view most pairs are between a particle and
a copy 1.2 m away, whose kernel is below exp(-30), and skipping them cuts the pass to a fraction of its dense cost.
The rows go through in cache-sized chunks; with ``n_threads`` > 1 and enough pairs they are split across
threads (numpy releases the GIL in matmul and exp), though on a 2-core machine a second thread costs more
than it saves (an update of a one-mode view is slower with two KDE threads than with one). The features
are written by one compiled pass each (``kernels.kde_features``; ``_features`` below is the numpy
reference the tests compare it with); the N x M pass stays in numpy, whose vectorised float32 exp is
faster than a compiled loop: a numba version with a hand-vectorised exp ran no faster.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .kernels import kde_features, rows_within_reach

_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(n_threads: int) -> ThreadPoolExecutor:
    # One small shared pool per thread count; idle threads cost nothing and die with the interpreter.
    if n_threads not in _POOLS:
        _POOLS[n_threads] = ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="filter-kde")
    return _POOLS[n_threads]


@dataclass
class KdeLikelihood:
    """Per-particle normalised likelihood of one frame's samples (see the module docstring)."""

    log_l_N: np.ndarray  # (N,) log l_i, float64
    n_samples: int  # samples that entered the KDE (after dropping invalid rows and subsampling)
    outlier_weight: float  # the floor eps this frame used (ambiguous_outlier_weight on an ambiguous frame)
    # On a frame whose floor is not outlier_weight: the same likelihood with outlier_weight as its floor (what
    # a lost signal that must not change with the frame's ambiguity reads); None otherwise.
    log_l_base_N: np.ndarray | None = None


def _features(R_N33: np.ndarray, t_N3: np.ndarray, centre_3: np.ndarray, h: float, s: float,
              query: bool) -> np.ndarray:
    n = len(R_N33)
    t = (t_N3 - centre_3) / h
    F = np.empty((n, 14), dtype=np.float32)
    F[:, :3] = t
    F[:, 3:12] = R_N33.reshape(n, 9) * (1.0 / (math.sqrt(2.0) * s))
    c = -0.5 * np.einsum("ij,ij->i", t, t) - 3.0 / (4.0 * s * s)
    F[:, 12 if query else 13] = c
    F[:, 13 if query else 12] = 1.0
    return F


_PRUNE_LOG_K = 16.0  # pass 2 of the mode-balanced KDE skips particle-column pairs beyond this (_mode_balanced)
# Below this many kernel pairs kernel_sums stays on the calling thread: handing a chunk to another thread
# costs more than a small pass itself on a 2-core machine (500 x 64 pairs take longer on two threads than on one).
_PARALLEL_MIN_PAIRS = 1 << 18
_CHUNK_ROWS = 256  # rows of the kernel matrix per pass: 256 x 256 float32 stays in L2 cache


def _row_sums(Q: np.ndarray, G_T: np.ndarray, A: np.ndarray | None = None) -> np.ndarray:
    """sum_j exp(max(q_i . g_j, -80)) for every row, in cache-sized chunks (matmul, clamp, exp, mat-vec).

    With an assignment matrix ``A`` (m, K) (one-hot: sample j belongs to cluster k) the sums are taken per
    cluster instead, (n, K).
    """
    n, m = len(Q), G_T.shape[1]
    ones = np.ones(m, dtype=np.float32) if A is None else A
    out = np.empty((n,) + ones.shape[1:], dtype=np.float32)
    buf = np.empty((min(n, _CHUNK_ROWS), m), dtype=np.float32)
    for s in range(0, n, _CHUNK_ROWS):
        b = buf[:min(_CHUNK_ROWS, n - s)]
        np.matmul(Q[s:s + _CHUNK_ROWS], G_T, out=b)
        # exp of a log-kernel below ~-87 lands in float32 subnormals, which the CPU handles far more slowly (a
        # full N x M exp took several times as long when most pairs lie between different modes). Clamping at
        # -80 adds at most M * 2e-35 to a sum, far below the outlier floor.
        np.maximum(b, -80.0, out=b)
        np.exp(b, out=b)
        # A float32 mat-vec is several times faster than a float64 reduction; terms are in [0, 1], so no
        # precision issue.
        np.matmul(b, ones, out=out[s:s + _CHUNK_ROWS])
    return out.astype(np.float64)


def kernel_sums(Q: np.ndarray, G: np.ndarray, n_threads: int = 1, A: np.ndarray | None = None) -> np.ndarray:
    """sum_j exp(q_i . g_j) for query features Q (n, 14) and sample features G (m, 14), float64 (n,);
    weighted by a vector ``A`` (m,), or per cluster (n, K) with an assignment matrix ``A`` (m, K)."""
    G_T = np.ascontiguousarray(G.T)
    if n_threads <= 1 or len(Q) * len(G) < _PARALLEL_MIN_PAIRS:
        return _row_sums(Q, G_T, A)
    # The calling thread takes the first chunk itself: handing every chunk to the pool and waiting costs a
    # thread wake-up more (kernel_sums was measurably slower that way at N = 2000, M = 256).
    first, *rest = np.array_split(Q, n_threads)
    futures = [_pool(n_threads - 1).submit(_row_sums, c, G_T, A) for c in rest]
    return np.concatenate([_row_sums(first, G_T, A)] + [f.result() for f in futures])


def kde_likelihood(R_N33: np.ndarray, t_N3: np.ndarray, samples_R_M33: np.ndarray, samples_t_M3: np.ndarray,
                   *, bandwidth_trans_m: float, bandwidth_rot_deg: float, outlier_weight: float,
                   rng: np.random.Generator, max_samples: int | None = 256, n_reference: int = 64,
                   n_threads: int = 1, mode_weight_power: float = 1.0, mode_cell_m: float = 0.3,
                   mode_rot_deg: float = 30.0, mode_min_fraction: float = 0.05,
                   ambiguous_outlier_weight: float | None = None, ambiguous_top_share: float = 0.9) -> KdeLikelihood:
    """Normalised KDE likelihood l_i of particles (R_N33, t_N3) given valid samples (M >= 1).

    ``mode_weight_power`` alpha < 1 turns on the mode-balanced form (see :func:`_mode_balanced`): the
    samples are clustered into modes and the weight the network gave each mode enters as
    (share / largest share) ** alpha; alpha = 1 is the plain KDE, alpha = 0 counts every mode as fully
    supported.

    ``ambiguous_outlier_weight``: the floor of an *ambiguous* frame, one whose largest mode holds under
    ``ambiguous_top_share`` of the samples (None: ``outlier_weight`` on every frame). A learned posterior
    misses some true modes of an ambiguous view (on the ceiling's views without a landmark it covers about
    half of them), so on such a frame a pose far from every sample is much less unlikely than on a frame
    whose samples name one place.
    """
    M = len(samples_R_M33)
    if max_samples is not None and M > max_samples:
        keep = rng.choice(M, size=max_samples, replace=False)
        samples_R_M33, samples_t_M3 = samples_R_M33[keep], samples_t_M3[keep]
        M = max_samples
    h = float(bandwidth_trans_m)
    s = math.radians(bandwidth_rot_deg)
    centre = samples_t_M3.mean(axis=0)
    # The features in one compiled pass each (kernels.kde_features; _features is the numpy reference).
    G = np.empty((M, 14), dtype=np.float32)
    kde_features(np.ascontiguousarray(samples_R_M33, dtype=float), np.ascontiguousarray(samples_t_M3, dtype=float),
                 centre, h, s, False, G, 0)
    eps = float(outlier_weight)  # 0 < eps < 1, checked by FilterConfig
    if mode_weight_power < 1.0 or ambiguous_outlier_weight is not None:
        label_M = sample_modes(samples_R_M33, samples_t_M3, mode_cell_m, mode_rot_deg)
        if ambiguous_outlier_weight is not None and _largest_share(label_M) < ambiguous_top_share:
            eps = float(ambiguous_outlier_weight)
        if mode_weight_power < 1.0 and label_M.max() > 0:
            log_l = _mode_balanced(R_N33, t_N3, G, label_M, centre, h, s, eps, n_threads,
                                   mode_weight_power, mode_min_fraction, n_reference)
            return KdeLikelihood(log_l_N=log_l, n_samples=M, outlier_weight=eps,
                                 log_l_base_N=_refloored(log_l, eps, float(outlier_weight)))
    n_ref = min(n_reference, M)
    N = len(R_N33)
    Q = np.empty((N + n_ref, 14), dtype=np.float32)
    kde_features(np.ascontiguousarray(R_N33, dtype=float), np.ascontiguousarray(t_N3, dtype=float), centre, h, s,
                 True, Q, 0)
    Q[N:] = G[:n_ref, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 12]]  # the same samples as queries
    sums = kernel_sums(Q, G, n_threads)
    # p_bar from the reference samples; each includes its own kernel (= 1), so the mean is >= 1 / M > 0.
    p_bar = float(sums[N:].mean())
    # log l = log((1 - eps) p / p_bar + eps): finite even where p = 0 (a particle far from every sample).
    log_l = np.log(sums[:N] * ((1.0 - eps) / p_bar) + eps)
    return KdeLikelihood(log_l_N=log_l, n_samples=M, outlier_weight=eps,
                         log_l_base_N=_refloored(log_l, eps, float(outlier_weight)))


def _refloored(log_l_N: np.ndarray, eps: float, eps_base: float) -> np.ndarray | None:
    """log l with the floor eps_base instead of eps: l = (1 - eps) k + eps for the kernel term k in [0, 1],
    so l_base = (l - eps) (1 - eps_base) / (1 - eps) + eps_base. None when eps is eps_base."""
    if eps == eps_base:
        return None
    k = np.maximum(np.exp(log_l_N) - eps, 0.0) / (1.0 - eps)
    return np.log(k * (1.0 - eps_base) + eps_base)


def logsumexp(x: np.ndarray) -> float:
    """log sum exp of a 1-D array, max-shifted. By hand: scipy.special.logsumexp spends more on array-API
    dispatch than on the arithmetic for 2000 numbers (the filter calls this twice a step)."""
    m = float(x.max())
    return m + math.log(float(np.exp(x - m).sum()))


def top_mode_share(R_M33: np.ndarray, t_M3: np.ndarray, cell_m: float, rot_deg: float) -> float:
    """The share of the samples in their largest mode (the clustering of the mode-balanced KDE): 1 for a
    unimodal sample set, about 1/K for K equal modes."""
    if len(R_M33) == 0:
        return 0.0
    return _largest_share(sample_modes(R_M33, t_M3, cell_m, rot_deg))


def _largest_share(label_M: np.ndarray) -> float:
    """The share of the samples in the largest mode, from their mode labels."""
    return float(np.bincount(label_M).max() / len(label_M))


def sample_modes(R_M33: np.ndarray, t_M3: np.ndarray, cell_m: float, rot_deg: float) -> np.ndarray:
    """Mode label 0..K-1 of every sample: the clustering of the particle estimate, with equal weights."""
    from .estimate import rotation_groups, translation_components

    w = np.full(len(R_M33), 1.0 / len(R_M33))
    group = rotation_groups(R_M33, w, rot_deg)
    comp = translation_components(t_M3, cell_m, w, 0.0, group)
    remap = np.cumsum(np.bincount(comp) > 0) - 1  # labels 0..K-1 in order (np.unique sorts: slower)
    return remap[comp]


def _mode_balanced(R_N33, t_N3, G, label_M, centre, h, s, eps, n_threads, alpha, min_fraction,
                   n_reference) -> np.ndarray:
    """log l_i of the mode-balanced likelihood

        l_i = (1 - eps) max_k c_k p_k(x_i) / p_bar_k + eps,   c_k = (pi_k / pi_max) ** alpha * min(1, pi_k / f)

    with p_k the KDE of the samples of mode k alone, p_bar_k its mean value at those samples (estimated at
    the first max(16, n_reference pi_k) of them), pi_k the share
    of the samples in mode k and f = ``min_fraction``.

    Why: a learned posterior (the paper's CVAE) finds the modes of an ambiguous view far better than it
    weighs them. On the ceiling the true modes of a view without a landmark render the *same* image, yet the
    network gives one of them 2-5x the samples of another, and a different one from frame to frame. With
    the plain KDE that bias moves the belief between modes the image cannot tell apart, and the drop of
    the tracked mode's likelihood looks like a kidnapping to Augmented MCL, which injects particles at the
    other modes. With alpha < 1 a particle on any mode the network proposes scores about the same, so what
    decides between such modes is the odometry and the frames that do tell them apart. Modes holding under
    ``min_fraction`` of the samples are scaled down, so a few stray samples do not count as a mode.
    """
    M = len(G)  # G: the samples' kernel features (M, 14)
    K = int(label_M.max()) + 1
    counts = np.bincount(label_M, minlength=K)
    share = counts / M
    # Columns of pass 2: one per mode holding at least min_fraction of the samples, and one for all the
    # smaller ones together. Those are scattered samples (often single ones), and their own columns would
    # make the pass cost grow with their number (up to ~40 on a bad frame); summed in one column they give
    # the same value wherever at most one of them is within reach of a particle.
    major = np.flatnonzero(share >= min_fraction)
    column = np.full(K, len(major), dtype=np.int64)
    column[major] = np.arange(len(major))
    # Samples sorted by (column, mode), stably: every mode and every column is a block of consecutive rows,
    # and inside a mode the samples keep their original (random) order.
    order = np.lexsort((label_M, column[label_M]))
    G, label = G[order], label_M[order]
    col = column[label]
    mode_first = np.empty(K, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, label[1:] != label[:-1]])
    mode_first[label[starts]] = starts
    # Reference samples for p_bar_k: the first few of every mode (n_reference split by share, >= 16 each).
    quota = np.minimum(counts, np.maximum(16, np.ceil(n_reference * share).astype(np.int64)))
    ref = np.flatnonzero(np.arange(M) - mode_first[label] < quota[label])
    # Pass 1, the reference samples against their own mode: p_bar_k (each includes itself, so >= 1).
    onehot = np.zeros((M, K), dtype=np.float32)
    onehot[np.arange(M), label] = 1.0
    Q_ref = G[ref][:, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 12]]  # reference samples as queries
    ref_label = label[ref]
    own = kernel_sums(Q_ref, G, 1, onehot)[np.arange(len(ref)), ref_label]
    p_bar = np.bincount(ref_label, weights=own, minlength=K) / quota
    gain = (share / share.max()) ** alpha * np.minimum(1.0, share / min_fraction) * (1.0 - eps) / p_bar
    # Pass 2, the particles, column by column, each against the particles within reach of its samples only:
    # log K_ij <= -|t_i - t_j|^2 / (2 h^2) (the rotation factor is <= 1), and a particle whose distance to
    # the bounding box of a column's translations exceeds sqrt(2 * _PRUNE_LOG_K) bandwidths gets 0 from it
    # instead of at most M * max(gain) * exp(-16) < 3e-5 (gain <= 1 - eps as p_bar_k >= 1), far below the
    # floor eps. With the look-alike modes of an ambiguous view (1.2 m apart on the ceiling, 8 bandwidths)
    # most particles are within reach of one or two modes, and the pass costs about that much less.
    Q = np.empty((len(R_N33), 14), dtype=np.float32)
    kde_features(np.ascontiguousarray(R_N33, dtype=float), np.ascontiguousarray(t_N3, dtype=float), centre, h, s,
                 True, Q, 0)
    N = len(Q)
    w_M = gain[label].astype(np.float32)
    bounds = np.searchsorted(col, np.arange(int(col[-1]) + 2))
    best = np.zeros(N)
    for c in range(len(bounds) - 1):  # every column holds samples: the major modes, and minor ones if any
        rows = slice(bounds[c], bounds[c + 1])
        box = G[rows, :3]
        idx, Q_near = rows_within_reach(Q, box.min(axis=0), box.max(axis=0), 2.0 * _PRUNE_LOG_K)
        if len(idx) == N:
            np.maximum(best, kernel_sums(Q, G[rows], n_threads, w_M[rows]), out=best)
        elif len(idx):
            best[idx] = np.maximum(best[idx], kernel_sums(Q_near, G[rows], n_threads, w_M[rows]))
    return np.log(best + eps)
