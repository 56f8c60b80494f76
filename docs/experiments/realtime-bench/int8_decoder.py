"""The shipped decoder in int8 (torch dynamic quantization of its Linear layers) against fp32, 8000 draws, one thread.

    .venv/bin/python docs/experiments/realtime-bench/int8_decoder.py

Prints the time of each (two rounds) and the largest difference of the outputs, against the outputs' own scale.
"""
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from reloc.models.checkpoint import load_checkpoint  # noqa: E402

torch.set_num_threads(1)
model = load_checkpoint(ROOT / "reloc" / "assets" / "demo_ceiling.pt")
dec = model.decoder
q = torch.ao.quantization.quantize_dynamic(dec, {torch.nn.Linear}, dtype=torch.qint8)
x = torch.relu(torch.randn(8000, 64, generator=torch.Generator().manual_seed(0)))


def timed(f, n=20):
    f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e3


with torch.inference_mode():
    for _ in range(2):
        print(f"fp32 {timed(lambda: dec(x)):.1f} ms, int8 {timed(lambda: q(x)):.1f} ms")
    diff, scale = (dec(x) - q(x)).abs().max().item(), dec(x).abs().max().item()
    print(f"largest |fp32 - int8| {diff:.3f}, largest |fp32| {scale:.3f}")
