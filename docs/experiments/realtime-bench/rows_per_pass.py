"""The shipped model's draws and critic (1000 samples, importance x8: 8000 draws), by rows per pass.

    .venv/bin/python docs/experiments/realtime-bench/rows_per_pass.py [--rounds 30] [--threads 2]

Lanes, interleaved round by round (a slow minute falls on all alike), median and p95 ms of
``sample_tensors`` on one image's features:
- ``before``: one pass over all 8000 draws, the critic's first layer on the concatenated [pose, context] input;
- ``one pass``: one pass, the context's share of the critic's first layer taken once per image;
- ``R rows``: passes of R draws (``reloc.models.cvae.INFERENCE_ROWS``), the context taken once.
Run it with nothing else on the machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

import reloc.models.cvae as cvae  # noqa: E402
from reloc.inference.sampling import sample_tensors  # noqa: E402
from reloc.models.base import CRITIC_FREQUENCIES, matrix_to_rotation_6d, positional_encoding  # noqa: E402
from reloc.models.checkpoint import load_checkpoint  # noqa: E402


def concatenated_critic(self, context_BC, R_BK33, t_n_BK3):
    """The critic as it was: its whole first layer over [encoded pose, context] for every draw, one pass."""
    y = positional_encoding(torch.cat([t_n_BK3, matrix_to_rotation_6d(R_BK33)], -1).float(), CRITIC_FREQUENCIES)
    c = context_BC.unsqueeze(1)
    return self.critic(torch.cat([y, c.expand(-1, y.shape[1], -1)], -1)).squeeze(-1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rows", type=int, nargs="+", default=[256, 512, 1024, 2048])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model_name = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if ln.startswith("Model name")), "?")
    print(f"CPU: {model_name}, torch threads {args.threads}")
    model = load_checkpoint(ROOT / "reloc" / "assets" / "demo_ceiling.pt")
    feats = torch.randn(1, model.features.out_dim, generator=torch.Generator().manual_seed(0))
    factored = type(model).critic_logits
    lanes = {"before": (10**9, True), "one pass": (10**9, False), **{f"{r} rows": (r, False) for r in args.rows}}
    times: dict[str, list[float]] = {k: [] for k in lanes}
    keep: dict[str, np.ndarray] = {}
    for round_ in range(args.rounds + 2):  # two warm-up rounds
        order = list(lanes)[round_ % len(lanes):] + list(lanes)[:round_ % len(lanes)]
        for name in order:
            rows, old = lanes[name]
            cvae.INFERENCE_ROWS = rows
            type(model).critic_logits = concatenated_critic if old else factored
            g = torch.Generator().manual_seed(1)
            t0 = time.perf_counter()
            R, t = sample_tensors(model, None, 1000, generator=g, features=feats, importance_factor=8)
            dt = time.perf_counter() - t0
            if round_ >= 2:
                times[name].append(dt * 1e3)
            keep[name] = t.numpy()
    type(model).critic_logits = factored
    ref = keep["before"]
    print(f"{'lane':>10} | median ms | p95 ms | x before | max |t - before's t| (normalised units)")
    base = float(np.median(times["before"]))
    for name, ms in times.items():
        med, p95 = float(np.median(ms)), float(np.percentile(ms, 95))
        print(f"{name:>10} | {med:9.2f} | {p95:6.2f} | {med / base:8.2f} | {np.abs(keep[name] - ref).max():.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
