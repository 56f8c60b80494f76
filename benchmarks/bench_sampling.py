"""Milliseconds to draw 1000 pose samples for one image: 128 and 224 px, fp32 and bf16, 2 threads.

Run: .venv/bin/python benchmarks/bench_sampling.py [--reps 50] [--threads 2]
Prints the median (and 10th percentile) over the repetitions, after a warm-up, for the paper's model
(ResNet-18, average pooling) and the CPU preset's (resnet10, CoordConv + flatten), from a prepared batch;
plus the decoder alone, the importance critic's resampling
(``--importance-factor``) on top of a batch's features, and the uint8 -> tensor preparation.
Weights are random: speed does not depend on them.
The target is <= 5 ms per 1000 samples at 224 px on 2 cores.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from reloc.config import ModelConfig, load_recipe, updated
from reloc.device import bf16_is_fast
from reloc.inference.sampling import prepare_images, sample_tensors
from reloc.models import build_model
from reloc.models.base import PoseNormalization


def timed(fn, reps: int) -> tuple[float, float]:
    for _ in range(5):
        fn()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 10))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--n", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cpu = torch.device("cpu")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, cpu capability "
          f"{torch.backends.cpu.get_cpu_capability()}, native bf16: {bf16_is_fast(cpu)}")
    print(f"{'size':>5} {'model':>14} {'precision':>9} {'median ms':>10} {'p10 ms':>8}")
    norm = PoseNormalization((0.0, 0.0, 0.0), 1.0)
    generator = torch.Generator().manual_seed(0)
    for size in (128, 224):
        for head, kw in (("paper", {}), ("cpu preset", dict(load_recipe("cpu").model.__dict__))):
            cfg = updated(ModelConfig(**kw), image_size=size, resize_size=size)
            torch.manual_seed(0)
            model = build_model("cvae", cfg, norm).eval()
            x = torch.rand(1, 3, size, size)
            for precision in ("fp32", "bf16"):
                med, p10 = timed(lambda m=model, p=precision, x=x: sample_tensors(m, x, args.n, precision=p,
                                                                                   generator=generator), args.reps)
                print(f"{size:>5} {head:>14} {precision:>9} {med:>10.2f} {p10:>8.2f}")
    feats = torch.rand(1, 512)
    with torch.inference_mode():
        med, p10 = timed(lambda: model.sample_from_features(feats, args.n, generator), args.reps)
    print(f"decoder alone, {args.n} latents: median {med:.2f} ms (p10 {p10:.2f})")
    critic_model = build_model("cvae", updated(model.config, critic_depth=3), norm).eval()
    with torch.inference_mode():
        for factor in (1, 8):
            med, p10 = timed(lambda k=factor: sample_tensors(critic_model, x, args.n, features=feats,
                                                             generator=generator, importance_factor=k), args.reps)
            print(f"from features, {args.n} samples with --importance-factor {factor} (decoder"
                  f"{' + critic on ' + str(factor * args.n) + ' proposals + resampling' if factor > 1 else ''}): "
                  f"median {med:.2f} ms (p10 {p10:.2f})")
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    cfg224 = ModelConfig()
    med, p10 = timed(lambda: prepare_images(image, cfg224, cpu), args.reps)
    print(f"prepare one 640x480 uint8 image -> 224 crop: median {med:.2f} ms (p10 {p10:.2f})")


if __name__ == "__main__":
    main()
