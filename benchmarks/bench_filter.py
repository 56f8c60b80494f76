"""Latency of one particle-filter update (N = 2000 particles, M = 1000 samples), in total and per part.

    .venv/bin/python benchmarks/bench_filter.py [--frames 400] [--threads 2] [--particles 2000] [--samples 1000]

The scene is built here (no dependency on sequences/): a robot driving a smooth path whose view is
ambiguous between 4 symmetric copies of its pose (lattice translations and a 180-degree turn; ``--modes 1``
for an unambiguous view, where every sample and particle is near the truth); samples are
drawn around the copies, as a CVAE trained on such a scene would give them, and are passed both as the
measurement and as the proposal (Augmented-MCL injection on). Every step resamples or not as the filter
decides, so the "resample" column includes steps without a resampling; ``--force-resample`` makes every
step resample (ess_threshold = 1) to time the worst case.

Target: one update in at most 2 ms on 2 threads. The machine is shared: the load average is
printed with the figures; p10 and the CPU time of a step (process time, all threads; with one KDE thread it
is the compute cost, which contention inflates far less than wall time) are the best guides to an idle
machine. ``process_time`` has a coarse tick on some kernels, so read its median, not single steps.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
from scipy.spatial.transform import Rotation

from filter import FilterConfig, ParticleFilter, se3_exp
from reloc_io.settings import default_of


def _pose(x, y, yaw, z=1.5):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


def _samples(modes_K44, m, rng):
    k = rng.integers(0, len(modes_K44), m)
    xi = rng.standard_normal((m, 6)) * np.r_[[0.05] * 3, [math.radians(2.0)] * 3]
    R_xi, t_xi = se3_exp(xi)
    R = modes_K44[k, :3, :3]
    return R @ R_xi, modes_K44[k, :3, 3] + np.einsum("nij,nj->ni", R, t_xi)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--modes", type=int, default=4, choices=[1, 2, 3, 4],
                    help="copies of the pose the view fits (1: an unambiguous view, every sample near the truth)")
    ap.add_argument("--threads", type=int, default=default_of(FilterConfig, "n_threads"),
                    help="KDE threads (default: the filter's; the machine has 2 cores, and a second KDE thread "
                         "costs more than it saves on this VM)")
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--kde-max-samples", type=int, default=default_of(FilterConfig, "kde_max_samples"))
    ap.add_argument("--resample-backend", default="numpy", choices=["numpy", "filterpy"])
    ap.add_argument("--force-resample", action="store_true")
    ap.add_argument("--mode-weight-power", type=float, default=default_of(FilterConfig, "mode_weight_power"),
                    help="1 = the plain KDE (no clustering of the samples)")
    ap.add_argument("--injection-min-top-share", type=float,
                    default=default_of(FilterConfig, "injection_min_top_share"),
                    help="the ambiguity gate (0 = off)")
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    G = np.tile(np.eye(4), (4, 1, 1))
    G[1, 0, 3], G[2, 1, 3] = 1.2, 1.2
    G[3, :3, :3] = Rotation.from_euler("z", math.pi).as_matrix()
    G = G[:args.modes]
    inc = _pose(0.5 / 15, 0.0, 0.3 / 15, z=0.0)
    cfg = FilterConfig(n_particles=args.particles, n_threads=args.threads, kde_max_samples=args.kde_max_samples,
                       resample_backend=args.resample_backend, ess_threshold=1.0 if args.force_resample else 0.5,
                       mode_weight_power=args.mode_weight_power,
                       injection_min_top_share=args.injection_min_top_share)
    pf = ParticleFilter(cfg, np.random.default_rng(0))
    T = _pose(0.4, 0.3, 0.2)
    rows = []
    for f in range(args.frames):
        T = T @ inc
        R, t = _samples(G @ T, args.samples, rng)
        if f == 0:
            pf.initialize(R, t)
        c0 = time.process_time()
        r = pf.step(inc, R, t, R, t)
        rows.append({**r.timings_ms, "cpu (all threads)": (time.process_time() - c0) * 1e3})
    rows = rows[20:]  # warm-up: thread pool, threadpoolctl, caches
    parts = ["total", "check", "predict", "weight", "estimate", "resample", "cpu (all threads)"]
    print(f"filter update: N = {args.particles}, M = {args.samples} (KDE uses {cfg.kde_max_samples}), "
          f"{args.threads} KDE thread(s), resample backend {args.resample_backend}"
          f"{', resampling every step' if args.force_resample else ''}, mode_weight_power "
          f"{cfg.mode_weight_power}; {args.modes} mode(s); {len(rows)} steps; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'part (wall)':<18}{'median':>9}{'p10':>9}{'p90':>9}{'p99':>9}   (ms)")
    for p in parts:
        v = np.array([row[p] for row in rows])
        print(f"{p:<18}{np.median(v):9.3f}{np.percentile(v, 10):9.3f}{np.percentile(v, 90):9.3f}"
              f"{np.percentile(v, 99):9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
