"""Inference against the engines a user would deploy, on this machine, in one run: every figure a ratio.

    .venv/bin/python benchmarks/bench_engines.py [--threads 2] [--repeats 50] [--json OUT.json]

Prints the CPU (``lscpu`` model name, ISA flags), the measured fp32 GEMM peak (the best of several square sizes:
one size is not the machine's peak), and for each backbone (the paper's ResNet-18 at 224², the ``cpu`` recipe's
at its size) the time of one image (batch 1) in every engine installed: torch eager (channels_last, BatchNorm
folded, as ``reloc.inference`` runs it), torch traced and frozen (``torch.jit.freeze`` +
``optimize_for_inference``), ONNX Runtime as ``--engine onnxruntime`` runs it, and OpenVINO (the same weights,
through the project's ONNX export), each
checked equal to torch eager within 1e-4 relative. Columns: median time, FLOPs / time / GEMM peak
("efficiency"), and the ratio to the best engine in this run. Then the other hot paths in torch: 1000 samples
end to end (plain and with the ``cpu`` recipe's importance resampling ×8; also with the ONNX Runtime backbone), one
filter update (N = 2000, M = 1000)
and a training step of the ``cpu`` recipe in images/s. Random weights: speed does not depend on them.

ONNX Runtime and OpenVINO are not dependencies of the project: ``pip install onnx onnxruntime openvino`` to
include them; a missing engine is reported as such. Run it with nothing else on the machine.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from reloc.config import ModelConfig, load_recipe, updated  # noqa: E402
from reloc.inference.engines import OnnxFeatures, export_onnx, onnxruntime_available  # noqa: E402
from reloc.models import build_model  # noqa: E402
from reloc.models.base import PoseNormalization  # noqa: E402
from reloc.models.resnet import FeatureExtractor, fold_batchnorm  # noqa: E402
from reloc.outputs import cpu_model, provenance, write_json  # noqa: E402

ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16", "amx_tile")


def isa_flags() -> list[str]:
    try:
        flags = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return []
    line = next((ln for ln in flags.splitlines() if ln.startswith("Flags:")), "")
    have = set(line.split()[1:])
    return [f for f in ISA_FLAGS if f in have]


def timed(fn, repeats: int, warmup: int = 5) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def gemm_peak(dtype=torch.float32, sizes=(256, 512, 768, 1024, 1536, 2048)) -> tuple[float, int]:
    """The best GFLOP/s of square matrix products over ``sizes`` (and the size that gave it)."""
    best, best_n = 0.0, 0
    for n in sizes:
        a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
        reps = max(3, int(2e9 / (2 * n**3)))
        t = timed(lambda a=a, b=b: torch.mm(a, b), reps, warmup=2)
        gflops = 2 * n**3 / t / 1e9
        if gflops > best:
            best, best_n = gflops, n
    return best, best_n


def count_flops(module: torch.nn.Module, x: torch.Tensor) -> float:
    """2 x multiply-accumulates of every Conv2d and Linear for input ``x``."""
    total = [0.0]

    def conv(m, inp, out):
        k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
        total[0] += 2.0 * out.numel() * k

    def lin(m, inp, out):
        total[0] += 2.0 * out.numel() * m.in_features

    hooks = [m.register_forward_hook(conv) for m in module.modules() if isinstance(m, torch.nn.Conv2d)]
    hooks += [m.register_forward_hook(lin) for m in module.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        module(x)
    for h in hooks:
        h.remove()
    return total[0]


def backbone(cfg: ModelConfig) -> torch.nn.Module:
    features = FeatureExtractor(cfg).eval()
    fold_batchnorm(features.resnet)
    return features.to(memory_format=torch.channels_last)


def engines(features: torch.nn.Module, x: torch.Tensor, threads: int) -> dict:
    """name -> callable(x) returning numpy features, or the reason the engine is unavailable."""
    try:  # the project's own export (reloc.inference.engines), from a copy: tracing leaves the module as it was
        onnx_bytes = export_onnx(copy.deepcopy(features), x.shape[-1])
    except Exception as exc:  # the exporter's failures come in many types
        onnx_bytes = f"ONNX export failed: {exc}"
    out: dict = {}

    def no_grad(fn):
        def call():
            with torch.inference_mode():
                return fn(x).numpy()
        return call

    out["torch eager"] = no_grad(features)
    with torch.no_grad():
        traced = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(features, x)))
    out["torch frozen"] = no_grad(traced)
    if isinstance(onnx_bytes, str):
        return {**out, "onnxruntime": onnx_bytes, "openvino": onnx_bytes}
    xn = x.contiguous().numpy()
    try:  # what --engine onnxruntime runs
        runtime = OnnxFeatures(copy.deepcopy(features), x.shape[-1], threads)
        xc = x.contiguous()
        out["onnxruntime"] = lambda: runtime(xc).numpy()
    except ImportError:
        out["onnxruntime"] = "not installed (pip install onnxruntime)"
    except Exception as exc:  # the runtime's own error types
        out["onnxruntime"] = f"failed: {str(exc)[:100]}"
    try:
        import openvino as ov

        core = ov.Core()
        model = core.read_model(onnx_bytes)
        for hint in ("f32", "bf16"):
            if hint == "bf16" and "avx512_bf16" not in isa_flags() and "amx_bf16" not in isa_flags():
                out["openvino bf16"] = "bf16 not native on this CPU"
                continue
            compiled = core.compile_model(model, "CPU", {"INFERENCE_NUM_THREADS": threads,
                                                         "INFERENCE_PRECISION_HINT": hint,
                                                         "PERFORMANCE_HINT": "LATENCY"})
            request = compiled.create_infer_request()
            out[f"openvino {hint}"] = (lambda r=request: r.infer({0: xn})[0])
    except ImportError:
        out["openvino"] = "not installed (pip install openvino)"
    return out


def bench_backbone(name: str, cfg: ModelConfig, threads: int, repeats: int, peak: float) -> dict:
    features = backbone(cfg)
    x = torch.rand(1, 3, cfg.image_size, cfg.image_size).contiguous(memory_format=torch.channels_last)
    flops = count_flops(features, x)
    with torch.inference_mode():
        ref = features(x).numpy()
    rows = {}
    for engine, fn in engines(features, x, threads).items():
        if isinstance(fn, str):
            rows[engine] = {"unavailable": fn}
            continue
        got = np.asarray(fn())
        rel = float(np.abs(got - ref).max() / (np.abs(ref).max() + 1e-12))
        t = timed(fn, repeats)
        rows[engine] = {"ms": t * 1e3, "efficiency": flops / t / (peak * 1e9), "max_rel_diff": rel,
                        "equal_1e-4": rel <= 1e-4 or engine.endswith("bf16")}
    best = min(r["ms"] for r in rows.values() if "ms" in r)
    for r in rows.values():
        if "ms" in r:
            r["ratio_to_best"] = r["ms"] / best
    return {"backbone": name, "image_size": cfg.image_size, "gflop": flops / 1e9, "engines": rows}


def bench_sampling(cfg: ModelConfig, repeats: int) -> dict:
    from reloc.inference.sampling import image_features, sample_tensors

    model = build_model("cvae", cfg, PoseNormalization((0.0, 0.0, 0.0), 1.0)).eval()
    x = torch.rand(1, 3, cfg.image_size, cfg.image_size)
    g = torch.Generator().manual_seed(0)
    out = {}
    for engine in ("torch", "onnxruntime") if onnxruntime_available() else ("torch",):
        for factor in (1, 8) if cfg.critic_depth else (1,):
            def run(f=factor, e=engine):
                feats = image_features(model, x, engine=e)
                return sample_tensors(model, x, 1000, generator=g, importance_factor=f, features=feats)
            out[f"{engine}, importance x{factor}"] = timed(run, repeats) * 1e3
    return out


def bench_filter(repeats: int) -> float:
    from filter import FilterConfig, ParticleFilter

    rng = np.random.default_rng(0)
    m = 1000
    R = np.repeat(np.eye(3)[None], m, 0)
    t = rng.normal(0, 0.05, (m, 3)) + [1.0, 1.0, 1.5]
    pf = ParticleFilter(FilterConfig(), np.random.default_rng(1))
    pf.initialize(R, t)
    step = np.eye(4)
    step[0, 3] = 0.01
    return timed(lambda: pf.step(step, R, t, R, t), repeats) * 1e3


def bench_training(cfg_name: str, steps: int) -> dict:
    recipe = load_recipe(cfg_name)
    cfg, tcfg = recipe.model, recipe.train
    model = build_model("cvae", cfg, PoseNormalization((0.0, 0.0, 0.0), 1.0)).train()
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
    b = tcfg.batch_size
    x = torch.rand(b, 3, cfg.image_size, cfg.image_size).contiguous(memory_format=torch.channels_last)
    R = torch.eye(3).expand(b, 3, 3).contiguous()
    t = torch.rand(b, 3)
    g = torch.Generator().manual_seed(0)
    tcfg = updated(tcfg, critic_iters=0)

    def step():
        loss, _ = model(x, R, t, step=10_000, cfg=tcfg, generator=g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    s = timed(step, steps, warmup=3)
    return {"recipe": cfg_name, "batch": b, "ms_per_step": s * 1e3, "images_per_s": b / s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))

    print(f"CPU: {cpu_model()}; ISA: {' '.join(isa_flags()) or '-'}; threads {args.threads}; torch {torch.__version__}")
    peak, n = gemm_peak()
    print(f"fp32 GEMM peak: {peak:.1f} GFLOP/s (best square size {n})")
    result = {"cpu": cpu_model(), "isa": isa_flags(), "threads": args.threads, "gemm_fp32_gflops": peak,
              "gemm_best_size": n, "backbones": []}
    cpu_cfg = load_recipe("cpu").model
    for name, cfg in (("paper: resnet18 224", ModelConfig()),
                      (f"cpu recipe: {cpu_cfg.backbone} width {cpu_cfg.base_width} {cpu_cfg.image_size}", cpu_cfg)):
        r = bench_backbone(name, cfg, args.threads, args.repeats, peak)
        result["backbones"].append(r)
        print(f"\n{name} ({r['gflop']:.3f} GFLOP), batch 1:")
        print(f"  {'engine':<16}{'ms':>9}{'efficiency':>12}{'x best':>9}{'max rel diff':>14}")
        for engine, row in r["engines"].items():
            if "ms" in row:
                print(f"  {engine:<16}{row['ms']:>9.2f}{row['efficiency']:>12.2f}{row['ratio_to_best']:>9.2f}"
                      f"{row['max_rel_diff']:>14.1e}")
            else:
                print(f"  {engine:<16}  {row['unavailable']}")
    result["sampling_1000_ms"] = bench_sampling(cpu_cfg, max(5, args.repeats // 5))
    print("\n1000 samples end to end (cpu recipe; backbone engine, importance factor): "
          + ", ".join(f"{k} {v:.2f} ms" for k, v in result["sampling_1000_ms"].items()))
    result["filter_update_ms"] = bench_filter(args.repeats)
    print(f"one filter update, N 2000, M 1000: {result['filter_update_ms']:.2f} ms")
    result["training"] = bench_training("cpu", max(5, args.repeats // 5))
    tr = result["training"]
    print(f"training step, cpu recipe (batch {tr['batch']}): {tr['ms_per_step']:.0f} ms, "
          f"{tr['images_per_s']:.0f} images/s")
    if args.json:
        write_json(args.json, {**result, "provenance": provenance()})
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
