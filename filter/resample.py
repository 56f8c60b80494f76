"""Resampling: filterpy's algorithms driven by the filter's own np.random.Generator.

Two backends give the SAME indexes for the same generator state (tests/filter/test_resample.py checks it):

- ``"filterpy"`` calls ``filterpy.monte_carlo``. Its resamplers draw from ``numpy.random.random``, bound at
  import time into ``filterpy.monte_carlo.resampling`` (the legacy global RandomState). We point that
  module attribute at ``rng.random`` for the duration of one call, under a lock, so the draws come from our
  generator and the global state is never touched. Thread safety: two filters in one process serialise on
  the lock; other code calling filterpy's resamplers from another thread during that window would draw
  from our generator (harmless for them, but it would break our repeatability) - nothing in this project
  does that.
- ``"numpy"`` (the default) is the same algorithms written with ``np.searchsorted``. Written by hand because
  filterpy's systematic and stratified resamplers loop in Python, which at N = 2000 costs most of the 2 ms
  budget for a whole filter update; the vectorised version is much faster. They consume the generator exactly
  as filterpy does, so the two backends are interchangeable.

Residual resampling is ours in both backends: filterpy 2.0's ``residual_resample`` computes the residual as
``weights - num_copies`` instead of ``N * weights - num_copies`` (a filterpy bug,
https://github.com/rlabbe/filterpy/issues/290). The residual of every particle with at least one deterministic
copy becomes negative, the "cumulative sum" it searches is not monotone, and particles with large weights are
drawn too rarely in the random part. Our version uses the residual ``N w - floor(N w)``, so the expected number of
copies of particle i is exactly ``N w_i``.
"""

from __future__ import annotations

import threading
import typing

import numpy as np
from filterpy.monte_carlo import resampling as _fp

from .errors import FilterError

ResampleMethod = typing.Literal["systematic", "stratified", "multinomial", "residual"]
ResampleBackend = typing.Literal["numpy", "filterpy"]
METHODS = typing.get_args(ResampleMethod)
BACKENDS = typing.get_args(ResampleBackend)

_FILTERPY_LOCK = threading.Lock()


def _cumsum(weights_N: np.ndarray) -> np.ndarray:
    c = np.cumsum(weights_N)
    c[-1] = 1.0  # round-off: positions just below 1 must still find the last particle
    return c


def _systematic(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(w)
    positions = (rng.random() + np.arange(n)) / n
    return np.searchsorted(_cumsum(w), positions, side="right")


def _stratified(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(w)
    positions = (rng.random(n) + np.arange(n)) / n
    return np.searchsorted(_cumsum(w), positions, side="right")


def _multinomial(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.searchsorted(_cumsum(w), rng.random(len(w)))


def residual_resample(weights_N: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unbiased residual resampling: floor(N w_i) copies of each particle, the rest multinomial on the
    residuals N w_i - floor(N w_i) (see the module docstring for why not filterpy's)."""
    w = np.asarray(weights_N, dtype=float)
    n = len(w)
    nw = n * w
    copies = np.floor(nw).astype(np.int64)
    deterministic = np.repeat(np.arange(n), copies)
    n_rest = n - len(deterministic)
    if n_rest == 0:
        return deterministic
    residual = nw - copies
    rest = np.searchsorted(_cumsum(residual / residual.sum()), rng.random(n_rest))
    return np.concatenate([deterministic, rest])


_NUMPY = {"systematic": _systematic, "stratified": _stratified, "multinomial": _multinomial}
_FILTERPY = {"systematic": _fp.systematic_resample, "stratified": _fp.stratified_resample,
             "multinomial": _fp.multinomial_resample}


def _filterpy_call(fn, w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    with _FILTERPY_LOCK:
        saved = _fp.random
        _fp.random = rng.random  # filterpy calls random() and random(n); Generator.random accepts both
        try:
            return np.asarray(fn(w), dtype=np.int64)
        finally:
            _fp.random = saved


def resample_indexes(weights_N: np.ndarray, rng: np.random.Generator, method: str = "systematic",
                     backend: str = "numpy") -> np.ndarray:
    """Indexes (N,) of the particles to keep, drawn with ``method`` from normalised ``weights_N``."""
    if method not in METHODS:
        raise FilterError(f"resample method must be one of {METHODS}, got {method!r}")
    if backend not in BACKENDS:
        raise FilterError(f"resample backend must be one of {BACKENDS}, got {backend!r}")
    w = np.asarray(weights_N, dtype=float)
    if w.ndim != 1 or len(w) == 0 or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise FilterError(f"resample: weights must be a non-empty 1-D array of finite non-negative numbers, "
                          f"got shape {w.shape}")
    s = w.sum()
    if not s > 0:
        raise FilterError("resample: weights sum to zero")
    w = w / s
    if method == "residual":
        return residual_resample(w, rng)
    if backend == "filterpy":
        return _filterpy_call(_FILTERPY[method], w, rng)
    return np.minimum(_NUMPY[method](w, rng), len(w) - 1)
