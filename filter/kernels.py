"""Per-particle loops compiled with numba: the motion update, the rotation check, rotation groups, cluster moments.

Why by hand: at N = 2000 each of these was dozens of small numpy calls (the motion model alone about 40: the
exponential entry by entry, a batched 3x3 matmul, an einsum), and on this 2-core machine the cost per call,
not the arithmetic, took most of the 2 ms budget of a filter update (predict measured 0.57-0.88 ms in numpy).
One compiled pass over the particles does the same arithmetic in a few tens of microseconds. No library
offers these fused loops; the numpy formulations they replace stay in the package (``se3.se3_exp_rows``,
``estimate.rotation_groups_numpy``, ...) and the tests check every kernel against them.

All kernels are cached (compiled once per machine, then loaded by every later process) and ``nogil``. The cache
goes where numba puts it: ``NUMBA_CACHE_DIR`` when set, else ``__pycache__`` beside this file, else the user's
cache folder (``~/.cache/numba``); where none of them is writable (a package installed read-only for a user
without a writable home, as in some containers) to ``FALLBACK_CACHE_DIR`` in the system's temporary folder,
and only where that fails too are the kernels compiled in every process (``CACHED`` says which; ``cache_dir()``
says where).
They take and return float64 / int64 arrays and do no I/O.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable

import numba
import numpy as np
from numba import njit

FALLBACK_CACHE_DIR = os.path.join(tempfile.gettempdir(), f"numba-cache-{getattr(os, 'getuid', lambda: 0)()}")


def _cache_probe():  # pragma: no cover - never called: numba locates this module's cache by it
    pass


def _cache_locatable() -> bool:
    """Whether numba finds a writable folder for this module's cache, in its own order (NUMBA_CACHE_DIR, then
    ``__pycache__`` beside this file, then the user's cache folder)."""
    from numba.core.caching import FunctionCache

    try:
        FunctionCache(_cache_probe)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return False
    return True


def choose_cache(locatable: Callable[[], bool], use_dir: Callable[[str], None], fallback: str) -> bool:
    """Whether the kernels can be cached: where numba finds no writable folder of its own, ``use_dir(fallback)``
    points it at ``fallback`` first."""
    if locatable():
        return True
    use_dir(fallback)
    return locatable()


_configured_cache_dir = numba.config.CACHE_DIR
CACHED = choose_cache(_cache_locatable, lambda d: setattr(numba.config, "CACHE_DIR", d), FALLBACK_CACHE_DIR)

_SMALL_ANGLE = 1e-4  # same switch to Taylor series as se3._exp_coeffs


@njit(cache=CACHED, nogil=True)
def predict_poses(R_N33, t_N3, R_inc_33, t_inc_3, xi_6N, R_out_N33, t_out_N3):  # pragma: no cover - compiled
    """T_i @ T_inc @ exp(xi_i) for every particle (xi_i = column i of xi_6N, [rho, phi]); writes the outputs.

    The exponential is se3.se3_exp_rows entry by entry: R = cos t I + A [phi]x + B phi phi^T, and
    V rho = (1 - C t^2) rho + B (phi x rho) + C (phi . rho) phi.
    """
    for i in range(R_N33.shape[0]):
        r0, r1, r2 = xi_6N[0, i], xi_6N[1, i], xi_6N[2, i]
        x, y, z = xi_6N[3, i], xi_6N[4, i], xi_6N[5, i]
        th2 = x * x + y * y + z * z
        th = math.sqrt(th2)
        c = math.cos(th)
        if th < _SMALL_ANGLE:
            A = 1.0 - th2 / 6.0
            B = 0.5 - th2 / 24.0
            C = 1.0 / 6.0 - th2 / 120.0
        else:
            s = math.sin(th)
            A = s / th
            B = (1.0 - c) / th2
            C = (th - s) / (th2 * th)
        Bx, By, Bz = B * x, B * y, B * z
        Ax, Ay, Az = A * x, A * y, A * z
        e00, e01, e02 = c + Bx * x, Bx * y - Az, Bx * z + Ay
        e10, e11, e12 = Bx * y + Az, c + By * y, By * z - Ax
        e20, e21, e22 = Bx * z - Ay, By * z + Ax, c + Bz * z
        k = 1.0 - C * th2
        d = C * (x * r0 + y * r1 + z * r2)
        u0 = k * r0 + (By * r2 - Bz * r1) + d * x
        u1 = k * r1 + (Bz * r0 - Bx * r2) + d * y
        u2 = k * r2 + (Bx * r1 - By * r0) + d * z
        for a in range(3):
            p0, p1, p2 = R_N33[i, a, 0], R_N33[i, a, 1], R_N33[i, a, 2]
            # row a of R_i @ R_inc, and component a of R_i @ t_inc
            q0 = p0 * R_inc_33[0, 0] + p1 * R_inc_33[1, 0] + p2 * R_inc_33[2, 0]
            q1 = p0 * R_inc_33[0, 1] + p1 * R_inc_33[1, 1] + p2 * R_inc_33[2, 1]
            q2 = p0 * R_inc_33[0, 2] + p1 * R_inc_33[1, 2] + p2 * R_inc_33[2, 2]
            ta = p0 * t_inc_3[0] + p1 * t_inc_3[1] + p2 * t_inc_3[2]
            t_out_N3[i, a] = t_N3[i, a] + ta + (q0 * u0 + q1 * u1 + q2 * u2)
            R_out_N33[i, a, 0] = q0 * e00 + q1 * e10 + q2 * e20
            R_out_N33[i, a, 1] = q0 * e01 + q1 * e11 + q2 * e21
            R_out_N33[i, a, 2] = q0 * e02 + q1 * e12 + q2 * e22


@njit(cache=CACHED, nogil=True)
def rotation_errors(R_M33):  # pragma: no cover - compiled
    """(max |R^T R - I| entry, det R) of every matrix, from the six distinct column dot products."""
    M = R_M33.shape[0]
    err = np.empty(M)
    det = np.empty(M)
    for m in range(M):
        R = R_M33[m]
        e = 0.0
        for a in range(3):
            for b in range(a, 3):
                g = R[0, a] * R[0, b] + R[1, a] * R[1, b] + R[2, a] * R[2, b]
                e = max(e, abs(g - 1.0) if a == b else abs(g))
        err[m] = e
        det[m] = (R[0, 0] * (R[1, 1] * R[2, 2] - R[2, 1] * R[1, 2])
                  - R[0, 1] * (R[1, 0] * R[2, 2] - R[2, 0] * R[1, 2])
                  + R[0, 2] * (R[1, 0] * R[2, 1] - R[2, 0] * R[1, 1]))
    return err, det


@njit(cache=CACHED, nogil=True)
def rotation_groups(R_N33, w_N, min_trace, max_groups):  # pragma: no cover - compiled
    """Leader clustering (see estimate.rotation_groups_numpy): group index of every particle."""
    N = R_N33.shape[0]
    group = np.full(N, max_groups, dtype=np.int64)
    n_free = N
    for k in range(max_groups):
        lead = -1
        best = -np.inf
        for i in range(N):
            if group[i] == max_groups and w_N[i] > best:
                best = w_N[i]
                lead = i
        if lead < 0:
            break
        L = R_N33[lead]
        for i in range(N):
            if group[i] != max_groups:
                continue
            R = R_N33[i]
            tr = 0.0
            for a in range(3):
                for b in range(3):
                    tr += R[a, b] * L[a, b]
            if tr >= min_trace:
                group[i] = k
                n_free -= 1
        if n_free == 0:
            break
    return group


@njit(cache=CACHED, nogil=True)
def cluster_moments(label_N, w_N, t_N3, R_N33, K):  # pragma: no cover - compiled
    """Per label k < K (-1: none): weight, count, weighted mean t, covariance of t, weighted mean of R.

    Two passes (means, then centred second moments), so the covariance has no cancellation.
    """
    W = np.zeros(K)
    count = np.zeros(K, dtype=np.int64)
    mu = np.zeros((K, 3))
    cov = np.zeros((K, 3, 3))
    M = np.zeros((K, 3, 3))
    for i in range(label_N.shape[0]):
        k = label_N[i]
        if k < 0:
            continue
        w = w_N[i]
        W[k] += w
        count[k] += 1
        for a in range(3):
            mu[k, a] += w * t_N3[i, a]
            for b in range(3):
                M[k, a, b] += w * R_N33[i, a, b]
    for k in range(K):
        Wd = max(W[k], 1e-300)
        for a in range(3):
            mu[k, a] /= Wd
            for b in range(3):
                M[k, a, b] /= Wd
    for i in range(label_N.shape[0]):
        k = label_N[i]
        if k < 0:
            continue
        w = w_N[i]
        d0, d1, d2 = t_N3[i, 0] - mu[k, 0], t_N3[i, 1] - mu[k, 1], t_N3[i, 2] - mu[k, 2]
        cov[k, 0, 0] += w * d0 * d0
        cov[k, 0, 1] += w * d0 * d1
        cov[k, 0, 2] += w * d0 * d2
        cov[k, 1, 1] += w * d1 * d1
        cov[k, 1, 2] += w * d1 * d2
        cov[k, 2, 2] += w * d2 * d2
    for k in range(K):
        Wd = max(W[k], 1e-300)
        for a in range(3):
            for b in range(a, 3):
                cov[k, a, b] /= Wd
                cov[k, b, a] = cov[k, a, b]
    return W, count, mu, cov, M


@njit(cache=CACHED, nogil=True)
def kde_features(R_N33, t_N3, centre_3, h, s, query, out_F, row0):  # pragma: no cover - compiled
    """Rows row0.. of the float32 (n, 14) KDE features (measurement.py): [t/h, vec(R)/(sqrt 2 s), a, 1] for
    queries, [t/h, vec(R)/(sqrt 2 s), 1, b] for samples; a = b = -|t/h|^2 / 2 - 3 / (4 s^2); t about centre_3."""
    inv_h = 1.0 / h
    rot_scale = 1.0 / (math.sqrt(2.0) * s)
    const = 3.0 / (4.0 * s * s)
    col_c, col_1 = (12, 13) if query else (13, 12)
    for i in range(R_N33.shape[0]):
        r = row0 + i
        x = (t_N3[i, 0] - centre_3[0]) * inv_h
        y = (t_N3[i, 1] - centre_3[1]) * inv_h
        z = (t_N3[i, 2] - centre_3[2]) * inv_h
        out_F[r, 0], out_F[r, 1], out_F[r, 2] = x, y, z
        for a in range(3):
            for b in range(3):
                out_F[r, 3 + 3 * a + b] = R_N33[i, a, b] * rot_scale
        out_F[r, col_c] = -0.5 * (x * x + y * y + z * z) - const
        out_F[r, col_1] = 1.0


@njit(cache=CACHED, nogil=True)
def _find(parent, a):  # pragma: no cover - compiled
    while parent[a] != a:
        parent[a] = parent[parent[a]]  # path halving
        a = parent[a]
    return a


@njit(cache=CACHED, nogil=True)
def grid_components(t_N3, cell_m, w_N, min_cell_weight, group_N, half_neighbours_K3, max_cells):
    # pragma: no cover - compiled
    """Dense-grid version of estimate.translation_components (same labels: the root of a component is its
    first occupied cell in key order). Returns (False, empty) when the grid would exceed ``max_cells``."""
    N = t_N3.shape[0]
    cells = np.empty((N, 3), dtype=np.int64)
    lo = np.full(3, np.iinfo(np.int64).max)
    hi = np.full(3, np.iinfo(np.int64).min)
    n_groups = 0
    for i in range(N):
        n_groups = max(n_groups, group_N[i] + 1)
        for a in range(3):
            c = np.int64(math.floor(t_N3[i, a] / cell_m))
            cells[i, a] = c
            lo[a] = min(lo[a], c)
            hi[a] = max(hi[a], c)
    d0, d1, d2 = hi[0] - lo[0] + 3, hi[1] - lo[1] + 3, hi[2] - lo[2] + 3  # an empty layer on each side
    size = n_groups * d0 * d1 * d2
    if size > max_cells:
        return False, np.empty(0, dtype=np.int64)
    key = np.empty(N, dtype=np.int64)
    cell_w = np.zeros(size)
    cell_n = np.zeros(size, dtype=np.int64)
    for i in range(N):
        k = ((group_N[i] * d0 + cells[i, 0] - lo[0] + 1) * d1 + (cells[i, 1] - lo[1] + 1)) * d2 \
            + (cells[i, 2] - lo[2] + 1)
        key[i] = k
        cell_w[k] += w_N[i]
        cell_n[k] += 1
    cell_id = np.full(size, -1, dtype=np.int64)
    occ_keys = np.empty(min(size, N), dtype=np.int64)
    n_occ = 0
    for k in range(size):
        if cell_n[k] > 0 and (cell_w[k] >= min_cell_weight if min_cell_weight > 0 else cell_w[k] > 0):
            cell_id[k] = n_occ
            occ_keys[n_occ] = k
            n_occ += 1
    if n_occ == 0:  # no cell heavy enough: every occupied cell counts
        for k in range(size):
            if cell_n[k] > 0:
                cell_id[k] = n_occ
                occ_keys[n_occ] = k
                n_occ += 1
    n_off = half_neighbours_K3.shape[0]
    offsets = np.empty(n_off, dtype=np.int64)
    for j in range(n_off):
        offsets[j] = (half_neighbours_K3[j, 0] * d1 + half_neighbours_K3[j, 1]) * d2 + half_neighbours_K3[j, 2]
    parent = np.arange(n_occ)
    for c in range(n_occ):
        for j in range(n_off):
            nb = cell_id[occ_keys[c] + offsets[j]]
            if nb >= 0:
                ra, rb = _find(parent, c), _find(parent, nb)
                if ra != rb:  # hook the larger root under the smaller: roots stay the smallest member
                    parent[max(ra, rb)] = min(ra, rb)
    label = np.empty(N, dtype=np.int64)
    for i in range(N):
        c = cell_id[key[i]]
        label[i] = _find(parent, c) if c >= 0 else -1
    return True, label


@njit(cache=CACHED, nogil=True)
def rows_within_reach(Q_N14, box_lo_3, box_hi_3, max_d2):  # pragma: no cover - compiled
    """Rows of the KDE query features whose translation part (columns 0-2) lies within sqrt(max_d2) of the
    box [box_lo_3, box_hi_3]: (their indexes, a contiguous copy of them). One pass instead of a dozen numpy
    calls on a strided (N, 3) view (measured 0.17 ms a column in numpy)."""
    N = Q_N14.shape[0]
    idx = np.empty(N, dtype=np.int64)
    n = 0
    for i in range(N):
        d2 = 0.0
        for a in range(3):
            q = Q_N14[i, a]
            d = max(box_lo_3[a] - q, q - box_hi_3[a], 0.0)
            d2 += d * d
        if d2 < max_d2:
            idx[n] = i
            n += 1
    out = np.empty((n, Q_N14.shape[1]), dtype=Q_N14.dtype)
    for r in range(n):
        out[r] = Q_N14[idx[r]]
    return idx[:n], out


@njit(cache=CACHED)
def tangent_noise(rng, n, sigma_trans, sigma_rot):  # pragma: no cover - compiled
    """(6, n) standard normals from the numpy Generator ``rng``, drawn in numpy's order (row by row: the same
    numbers as ``rng.standard_normal((6, n))``, and ``rng`` advances the same way), rows 0-2 scaled by
    sigma_trans and rows 3-5 by sigma_rot. numba runs numpy's own ziggurat on the generator's bit stream,
    without the per-call cost: 12 000 normals took 110 us here against 180 us in numpy."""
    out = np.empty((6, n))
    for a in range(6):
        s = sigma_trans if a < 3 else sigma_rot
        for i in range(n):
            out[a, i] = rng.standard_normal() * s
    return out


numba.config.CACHE_DIR = _configured_cache_dir  # each kernel's cache holds its folder already; others keep theirs


def cache_dir() -> str | None:
    """The folder the kernels are cached in (None: not cached, compiled in every process)."""
    return predict_poses.stats.cache_path if CACHED else None
