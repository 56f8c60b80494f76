"""Estimate: cluster weighted particles into pose hypotheses.

Two stages, each one compiled pass over the particles (``kernels.py``; the numpy formulations
``rotation_groups_numpy`` and ``translation_components_numpy`` are kept as references, and the latter
also serves grids too large to hold densely):
1. Rotation: leader clustering; the heaviest particle not yet grouped leads a group that takes every
   ungrouped particle within ``rot_split_deg`` of it; repeat (at most ``max_rot_splits`` groups, then one
   catch-all). This separates, e.g., the 180-degree yaw copies of a ceiling pose, even where they sit
   next to each other.
2. Translation, within each rotation group: particles fall into cubic cells of ``cell_m``; occupied cells
   (holding at least ``min_cell_weight``, so that a few stray particles cannot bridge two modes) touching
   each other (26-neighbourhood) form one component (union-find on the cell graph; a dense grid of the
   particles' bounding box, or sorted keys when that box is large, so the cost never depends on the extent
   of the scene).

Each hypothesis reports the weighted mean translation, the chordal mean rotation (SVD projection of the
weighted mean of R), the 3x3 weighted translation covariance and its total weight.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .se3 import make_T, project_to_so3

# Half of the 26 neighbour offsets: an undirected edge needs only one direction.
_HALF_NEIGHBOURS = np.array([o for o in itertools.product((-1, 0, 1), repeat=3) if o > (0, 0, 0)], dtype=np.int64)


@dataclass
class Hypothesis:
    """One mode of the particle belief."""

    T_world_cam: np.ndarray  # (4, 4) weighted mean translation + chordal mean rotation
    cov_t_33: np.ndarray  # (3, 3) weighted covariance of the particle translations, m^2, world axes
    weight: float  # sum of the normalised weights of its particles
    n_particles: int
    rot_std_deg: float  # weighted RMS angle to the mean rotation (chordal: sqrt(2 (1 - cos)), ~ the geodesic)

    @property
    def trans_std_m(self) -> float:
        """Standard deviation along the most uncertain direction (sqrt of the largest eigenvalue)."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov_t_33)[-1], 0.0)))

    def covariance_6x6(self) -> np.ndarray:
        """Pose covariance in ROS's order (x, y, z, roll, pitch, yaw; m^2 and rad^2), as AMCL publishes it.

        The translation block is the particles' weighted covariance; the rotation block is isotropic, from
        ``rot_std_deg`` (the clustering keeps one RMS angle, not a 3x3 rotation covariance); no cross terms.
        """
        cov = np.zeros((6, 6))
        cov[:3, :3] = self.cov_t_33
        cov[3:, 3:] = np.eye(3) * math.radians(self.rot_std_deg) ** 2 / 3.0  # RMS angle split over three axes
        return cov


def rotation_groups(R_N33: np.ndarray, w_N: np.ndarray, rot_split_deg: float, max_groups: int = 8) -> np.ndarray:
    """Leader clustering of rotations: group (N,) of every particle (compiled; see rotation_groups_numpy)."""
    min_trace = 1.0 + 2.0 * math.cos(math.radians(rot_split_deg))  # trace(R_a^T R_b) at that angle
    return kernels.rotation_groups(np.ascontiguousarray(R_N33, dtype=float), np.asarray(w_N, dtype=float),
                                   min_trace, max_groups)


def rotation_groups_numpy(R_N33: np.ndarray, w_N: np.ndarray, rot_split_deg: float,
                          max_groups: int = 8) -> np.ndarray:
    """Leader clustering of rotations in numpy (the reference for the compiled rotation_groups).

    The heaviest ungrouped particle leads a new group that takes every ungrouped particle within
    ``rot_split_deg`` of it; after ``max_groups`` leaders the rest share one catch-all group.
    """
    N = len(w_N)
    vecR = R_N33.reshape(N, 9)
    group = np.full(N, max_groups, dtype=np.int64)
    free = np.ones(N, dtype=bool)
    w_free = np.asarray(w_N, dtype=float).copy()
    min_trace = 1.0 + 2.0 * math.cos(math.radians(rot_split_deg))  # trace(R_a^T R_b) at that angle
    for k in range(max_groups):
        lead = int(np.argmax(w_free))
        take = free & (vecR @ vecR[lead] >= min_trace)
        group[take] = k
        free &= ~take
        if not free.any():
            break
        w_free[take] = -np.inf
    return group


def _union_find(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Root (the smallest member) of every node's connected component, for undirected edges (a, b).

    Written here rather than calling scipy.sparse.csgraph.connected_components because building the sparse
    matrix and symmetrising it cost a sizeable share of the whole update budget per call; hooking roots and
    pointer jumping on the edge arrays is several times cheaper for the few hundred cells of a typical belief.
    """
    parent = np.arange(n)
    while True:
        pa, pb = parent[a], parent[b]
        if np.array_equal(pa, pb):
            return parent
        np.minimum.at(parent, np.maximum(pa, pb), np.minimum(pa, pb))  # hook the larger root under the smaller
        while True:  # pointer jumping until every node points at its root
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            parent = pp


_DENSE_GRID_MAX = 1 << 18  # cells (groups x box) up to which the occupancy grid is a dense array


def translation_components(t_N3: np.ndarray, cell_m: float, w_N: np.ndarray | None = None,
                           min_cell_weight: float = 0.0, group_N: np.ndarray | None = None) -> np.ndarray:
    """Component label (N,) of the occupied ``cell_m`` cells each particle falls in.

    Cells of different ``group_N`` (e.g. rotation groups) never connect. A cell is occupied when its
    particles weigh at least ``min_cell_weight``: a few stray particles between two modes then cannot
    bridge them. Particles in lighter cells get the label -1 (unless no cell is heavy enough, in which case
    every cell counts). Labels are arbitrary non-negative integers (below the number of occupied cells).
    """
    N = len(t_N3)
    w = np.ones(N) if w_N is None else w_N
    g = np.zeros(N, dtype=np.int64) if group_N is None else group_N
    ok, label = kernels.grid_components(np.ascontiguousarray(t_N3, dtype=float), float(cell_m),
                                        np.asarray(w, dtype=float), float(min_cell_weight),
                                        np.asarray(g, dtype=np.int64), _HALF_NEIGHBOURS, _DENSE_GRID_MAX)
    if ok:  # the dense grid, compiled (one pass, no sorting); the numpy code below is the reference
        return label
    return translation_components_numpy(t_N3, cell_m, w, min_cell_weight, g)


def translation_components_numpy(t_N3: np.ndarray, cell_m: float, w_N: np.ndarray | None = None,
                                 min_cell_weight: float = 0.0, group_N: np.ndarray | None = None,
                                 dense_max: int | None = None) -> np.ndarray:
    """:func:`translation_components` in numpy: the dense grid up to ``dense_max`` cells (default
    ``_DENSE_GRID_MAX``), else sorted keys."""
    N = len(t_N3)
    w = np.ones(N) if w_N is None else w_N
    cells = np.floor(np.ascontiguousarray(t_N3.T) / cell_m).astype(np.int64)  # (3, N): fast row reductions
    cells -= cells.min(axis=1, keepdims=True)
    dims = cells.max(axis=1) + 3  # one empty layer on each side so neighbour keys never wrap
    g = np.zeros(N, dtype=np.int64) if group_N is None else group_N
    n_groups = int(g.max()) + 1
    key = ((g * dims[0] + cells[0] + 1) * dims[1] + (cells[1] + 1)) * dims[2] + (cells[2] + 1)
    # Flat key offsets of the 13 half-neighbours (same group).
    offsets = (_HALF_NEIGHBOURS[:, 0] * dims[1] + _HALF_NEIGHBOURS[:, 1]) * dims[2] + _HALF_NEIGHBOURS[:, 2]
    size = n_groups * int(np.prod(dims))
    if size <= (_DENSE_GRID_MAX if dense_max is None else dense_max):
        # Dense grid: cell weights by bincount, neighbours by direct lookup (no sorting at all).
        cell_w = np.bincount(key, weights=w, minlength=size)
        occ_keys = np.flatnonzero(cell_w >= min_cell_weight if min_cell_weight > 0 else cell_w > 0)
        if len(occ_keys) == 0:
            occ_keys = np.flatnonzero(np.bincount(key, minlength=size))
        cell_id = np.full(size, -1, dtype=np.int64)
        cell_id[occ_keys] = np.arange(len(occ_keys))
        nb = cell_id[occ_keys[:, None] + offsets[None]]
        a, j = np.nonzero(nb >= 0)
        root = _union_find(len(occ_keys), a, nb[a, j])
        particle_cell = cell_id[key]
    else:
        # Sparse: only the occupied keys, sorted, with neighbours found by binary search.
        uniq, inv = np.unique(key, return_inverse=True)
        occupied = np.bincount(inv, weights=w, minlength=len(uniq)) >= min_cell_weight
        if not occupied.any():
            occupied[:] = True
        occ_keys = uniq[occupied]
        n = len(occ_keys)
        nk = occ_keys[:, None] + offsets[None]
        pos = np.minimum(np.searchsorted(occ_keys, nk), n - 1)
        a, j = np.nonzero(occ_keys[pos] == nk)
        root = _union_find(n, a, pos[a, j])
        cell_id = np.full(len(uniq), -1, dtype=np.int64)
        cell_id[occupied] = np.arange(n)
        particle_cell = cell_id[inv]
    return np.where(particle_cell >= 0, root[np.maximum(particle_cell, 0)], -1)


def cluster_hypotheses(R_N33: np.ndarray, t_N3: np.ndarray, w_N: np.ndarray, *, cell_m: float = 0.3,
                       rot_split_deg: float = 30.0, min_weight: float = 0.02, min_cell_weight: float = 1e-3,
                       max_rot_splits: int = 8) -> list[Hypothesis]:
    """Hypotheses of weight >= ``min_weight`` (always at least the heaviest), heaviest first.

    ``w_N`` must be normalised (sum 1). Particles in cells lighter than ``min_cell_weight`` belong to no
    hypothesis, so the weights of the hypotheses can sum to slightly less than 1.
    """
    group = rotation_groups(R_N33, w_N, rot_split_deg, max_rot_splits)
    comp = translation_components(t_N3, cell_m, w_N, min_cell_weight, group)
    valid = comp >= 0
    comp_w = np.bincount(comp[valid], weights=w_N[valid])
    kept = np.flatnonzero(comp_w >= min_weight)
    if len(kept) == 0:
        kept = np.array([int(np.argmax(comp_w))])
    kept = kept[np.argsort(-comp_w[kept], kind="stable")]  # heaviest first
    remap = np.full(len(comp_w), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    K = len(kept)
    label = np.where(valid, remap[np.maximum(comp, 0)], -1)  # cluster 0..K-1 of every particle, or -1
    # Weight, count, mean and covariance of t and mean of R of every kept cluster in one compiled pass.
    W, counts, mu, cov, M_mean = kernels.cluster_moments(label, np.asarray(w_N, dtype=float),
                                                         np.ascontiguousarray(t_N3, dtype=float),
                                                         np.ascontiguousarray(R_N33, dtype=float), K)
    R_mean = project_to_so3(M_mean)  # the SVD projection of the weighted mean of R is the chordal mean
    # Spread in rotation without a pass over the particles: the weighted mean of trace(R_mean^T R_i) is
    # trace(R_mean^T M_mean), and 2 (1 - cos theta) = |R_i - R_mean|_F^2 / 2 ~ theta^2; so the RMS of
    # sqrt(2 (1 - cos theta)) (the "chordal angle", equal to theta to 1 % below 30 degrees) comes for free.
    mean_cos = (np.einsum("kij,kij->k", R_mean, M_mean) - 1.0) / 2.0
    rot_var = np.maximum(2.0 * (1.0 - mean_cos), 0.0)
    return [Hypothesis(T_world_cam=make_T(R_mean[k], mu[k]), cov_t_33=cov[k], weight=float(W[k]),
                       n_particles=int(counts[k]), rot_std_deg=float(np.degrees(np.sqrt(rot_var[k]))))
            for k in range(K) if k == 0 or W[k] >= min_weight]
