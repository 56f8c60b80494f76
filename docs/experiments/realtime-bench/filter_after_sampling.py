"""Does torch's OpenMP pool, spinning after a sampling call, slow the filter update that follows it?

    .venv/bin/python docs/experiments/realtime-bench/filter_after_sampling.py

One filter update (N 2000, on 1000 samples of the shipped model at importance x8) timed 40 times in each of three
lanes, interleaved: alone, right after a sampling call, and after a sampling call and a 2 ms sleep (spinning threads
would have stopped by then).
"""
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
from filter import FilterConfig, ParticleFilter  # noqa: E402
from reloc.inference.sampling import sample_tensors  # noqa: E402
from reloc.models.checkpoint import load_checkpoint  # noqa: E402

model = load_checkpoint(ROOT / 'reloc' / 'assets' / 'demo_ceiling.pt')
feats = torch.randn(1, model.features.out_dim)
g = torch.Generator().manual_seed(0)
R, t = sample_tensors(model, None, 1000, generator=g, features=feats, importance_factor=8)
R = R[0].double().numpy()
t = t[0].double().numpy()
pf = ParticleFilter(FilterConfig(), np.random.default_rng(1))
pf.initialize(R, t)
step = np.eye(4)
for _ in range(5):
    pf.step(step, R, t, R, t)
res = {"alone": [], "after sampling": [], "after sampling + 2 ms sleep": []}
for _ in range(40):
    for name in res:
        if name != "alone":
            sample_tensors(model, None, 1000, generator=g, features=feats, importance_factor=8)
        if "sleep" in name:
            time.sleep(0.002)
        t0 = time.perf_counter()
        pf.step(step, R, t, R, t)
        res[name].append((time.perf_counter() - t0) * 1e3)
for name, v in res.items():
    print(f"{name:>28}: median {np.median(v):.2f} ms, p95 {np.percentile(v, 95):.2f}")
