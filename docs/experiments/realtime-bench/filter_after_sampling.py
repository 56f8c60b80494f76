"""Does torch's OpenMP pool, spinning after a sampling call, slow the filter update that follows it?"""
import sys, time, numpy as np, torch
sys.path.insert(0, '/work/main')
from filter import FilterConfig, ParticleFilter
from reloc.models.checkpoint import load_checkpoint
from reloc.inference.sampling import sample_tensors
model = load_checkpoint('/work/main/reloc/assets/demo_ceiling.pt')
feats = torch.randn(1, model.features.out_dim)
g = torch.Generator().manual_seed(0)
R, t = sample_tensors(model, None, 1000, generator=g, features=feats, importance_factor=8)
R = R[0].double().numpy(); t = t[0].double().numpy()
pf = ParticleFilter(FilterConfig(), np.random.default_rng(1)); pf.initialize(R, t)
step = np.eye(4)
for _ in range(5): pf.step(step, R, t, R, t)
res = {"alone": [], "after sampling": [], "after sampling + 2 ms sleep": []}
for k in range(40):
    for name in res:
        if name != "alone":
            sample_tensors(model, None, 1000, generator=g, features=feats, importance_factor=8)
        if "sleep" in name:
            time.sleep(0.002)
        t0 = time.perf_counter(); pf.step(step, R, t, R, t); res[name].append((time.perf_counter() - t0) * 1e3)
for name, v in res.items():
    print(f"{name:>28}: median {np.median(v):.2f} ms, p95 {np.percentile(v, 95):.2f}")
