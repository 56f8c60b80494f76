"""Warm start: the filter's compiled loops are cached on disk, and a second process loads them instead of
compiling them again, wherever numba can write (its own places, else a folder in the temporary directory)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from filter.kernels import choose_cache

ROOT = Path(__file__).resolve().parents[2]

# One filter step in a fresh process; prints, per kernel, the cache hits and misses (numba's dispatcher stats)
# and where its cache is.
STEP = r"""
import json, time
import numpy as np
from scipy.spatial.transform import Rotation
from filter import FilterConfig, ParticleFilter, kernels

R = Rotation.random(300, random_state=1).as_matrix()
t = np.random.default_rng(0).normal(size=(300, 3))
pf = ParticleFilter(FilterConfig(n_particles=200), rng=np.random.default_rng(1))
T = np.eye(4)
T[0, 3] = 0.05
t0 = time.perf_counter()
pf.initialize(R, t)
pf.step(T, R, t, R, t)
first = time.perf_counter() - t0
stats = {name: {"hits": sum(f.stats.cache_hits.values()), "misses": sum(f.stats.cache_misses.values()),
                "path": f.stats.cache_path}
         for name, f in vars(kernels).items() if hasattr(f, "stats") and hasattr(f, "py_func")}
print(json.dumps({"first_s": first, "kernels": stats, "cache_dir": kernels.cache_dir()}))
"""


def _run(script: str, env_extra: dict | None = None, drop: tuple[str, ...] = ()) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update({"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **(env_extra or {})})
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=ROOT,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _assert_loaded_from_cache(out: dict) -> None:
    ran = {name: s for name, s in out["kernels"].items() if s["hits"] + s["misses"]}
    assert {"predict_poses", "tangent_noise", "kde_features", "cluster_moments"} <= set(ran)
    assert all(s["misses"] == 0 and s["hits"] > 0 for s in ran.values()), ran  # nothing compiled
    for name, s in ran.items():
        assert list(Path(s["path"]).glob(f"kernels.{name}-*.nbi")), (name, s["path"])  # the index numba reads


def test_a_second_process_loads_the_kernels_from_the_cache():
    first = _run(STEP)  # compiles what is not cached yet (a fresh checkout), and caches it
    assert first["cache_dir"] is not None and Path(first["cache_dir"]).is_dir()
    second = _run(STEP)
    _assert_loaded_from_cache(second)
    assert second["cache_dir"] == first["cache_dir"]


@pytest.mark.slow
def test_numba_cache_dir_is_used_and_populated(tmp_path):
    cache = tmp_path / "numba"
    first = _run(STEP, {"NUMBA_CACHE_DIR": str(cache)})  # compiles every kernel (seconds)
    assert all(s["misses"] > 0 for s in first["kernels"].values() if s["hits"] + s["misses"])
    assert Path(first["cache_dir"]).is_relative_to(cache) and list(cache.rglob("*.nbc"))
    _assert_loaded_from_cache(_run(STEP, {"NUMBA_CACHE_DIR": str(cache)}))


# numba's own places made unwritable (as for a package installed read-only and a read-only home), in a fresh
# process: the import must not fail, and the kernels are cached in the fallback folder under TMPDIR.
UNWRITABLE = r"""
import json, sys
from numba.core import caching
for cls in (caching.InTreeCacheLocator, caching.UserWideCacheLocator) + (
        (caching.UserProvidedCacheLocator,) if sys.argv[1] == "all" else ()):
    cls.from_function = classmethod(lambda cls, py_func, py_file: None)
import numba
from filter import kernels
print(json.dumps({"cached": kernels.CACHED, "cache_dir": kernels.cache_dir(), "fallback": kernels.FALLBACK_CACHE_DIR,
                  "config_after": numba.config.CACHE_DIR}))
"""


def test_without_a_writable_place_of_numbas_own_the_cache_goes_to_the_temporary_folder(tmp_path):
    env = {"TMPDIR": str(tmp_path)}
    out = _run(UNWRITABLE.replace("sys.argv[1]", "'own'"), env, drop=("NUMBA_CACHE_DIR",))
    assert out["cached"] and Path(out["fallback"]).is_relative_to(tmp_path)
    assert Path(out["cache_dir"]).is_relative_to(out["fallback"]) and Path(out["cache_dir"]).is_dir()
    assert out["config_after"] in ("", None)  # numba's setting as it was, for other modules
    # Not even the temporary folder: compiled in every process, and the import still works.
    out = _run(UNWRITABLE.replace("sys.argv[1]", "'all'"), env, drop=("NUMBA_CACHE_DIR",))
    assert out["cached"] is False and out["cache_dir"] is None


def test_choose_cache_points_numba_at_the_fallback_only_when_needed():
    used = []
    assert choose_cache(lambda: True, used.append, "/fallback") and used == []
    answers = iter([False, True])
    assert choose_cache(lambda: next(answers), used.append, "/fallback") and used == ["/fallback"]
    assert not choose_cache(lambda: False, used.append, "/fallback")
