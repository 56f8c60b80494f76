"""The demo's frame, stage by stage, per engine: where a `localize` frame's time goes on this machine.

    .venv/bin/python benchmarks/bench_frame.py [--frames 150] [--threads 2] [--importance 8 4] [--json OUT.json]

Prints the CPU (``lscpu`` model name) and its ISA flags, then for the shipped demo checkpoint on the demo's scene
(one synthetic ceiling sequence, 1000 samples a frame, the default filter, a file recording of every frame) the
median and p95 time of each stage of a frame:
- ``frame``: getting the frame (the synthetic scene renders it; a bag decodes it);
- ``backbone``: preparing the image and the image features, in each engine installed (torch, ONNX Runtime);
- ``decoder``: the CVAE's draws (importance factor K: K x 1000 of them);
- ``critic``: scoring the draws and keeping 1000 (sampling-importance-resampling; none for K = 1);
- ``filter``: one particle-filter update (N 2000, M 1000), also split into its parts;
- ``recording``: logging the frame to a Rerun file (image, samples, particles, hypotheses, plots);
and the whole frame, with the ratio of each engine's frame to the fastest. Every engine and factor runs on every
frame, in an order rotated from frame to frame, so that a slow minute of a shared machine falls on all alike. Run it
with nothing else on the machine: a second CPU job on the two cores slows every figure.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_engines import isa_flags  # noqa: E402

from filter import FilterConfig, ParticleFilter  # noqa: E402
from reloc.inference.engines import onnxruntime_available  # noqa: E402
from reloc.inference.sampling import image_features, importance_resample, prepare_images  # noqa: E402
from reloc.localization.sources import open_localize_sequence  # noqa: E402
from reloc.models.checkpoint import load_checkpoint  # noqa: E402
from reloc.outputs import cpu_model, write_json  # noqa: E402
from reloc.visualization.recording_content import FrameLog  # noqa: E402
from reloc.visualization.recording_lifecycle import make_recorder  # noqa: E402

DEMO = Path(__file__).resolve().parents[1] / "reloc" / "assets" / "demo_ceiling.pt"


def stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "mean_ms": float(a.mean())}


class Lane:
    """One engine and importance factor: its own filter, recording and timings, fed the same frames as the others."""

    def __init__(self, engine: str, factor: int, model, tmp: Path):
        self.engine, self.factor, self.model = engine, factor, model
        self.g = torch.Generator().manual_seed(0)
        self.pf = ParticleFilter(FilterConfig(), np.random.default_rng(1))
        self.rec = make_recorder(tmp / f"{engine}_x{factor}.rrd")
        self.parts: dict[str, list[float]] = {k: [] for k in STAGES}
        self.filter_parts: dict[str, list[float]] = {}

    def frame(self, i: int, seq, n: int, keep: bool) -> None:
        model, clock = self.model, time.perf_counter
        t0 = clock()
        frame = seq[i]
        t1 = clock()
        with torch.inference_mode():
            x = prepare_images(frame.image, model.config, torch.device("cpu"))
            feats = image_features(model, x, engine=self.engine)
            t2 = clock()
            R, t_n = model.sample_from_features(feats, n * self.factor, self.g)
            t3 = clock()
            if self.factor > 1:
                R, t_n = importance_resample(model, feats.float(), R, t_n, n, self.g)
            t = model.denormalize_t(t_n)
        R_M, t_M = R[0].double().numpy(), t[0].double().numpy()
        t4 = clock()
        res = None
        if not self.pf.initialized:
            self.pf.initialize(R_M, t_M)
        else:
            res = self.pf.step(frame.T_prev_cur, R_M, t_M, R_M, t_M)
        t5 = clock()
        ps = self.pf.particles
        self.rec.log_frame(FrameLog(
            index=i, timestamp=frame.timestamp, image=frame.image, intrinsics=seq.intrinsics,
            T_world_cam_gt=frame.T_world_cam, T_world_cam_est=None if res is None else res.estimate.T_world_cam,
            samples_t_M3=t_M, particles_t_N3=ps.t_N3, particles_w_N=ps.weights(),
            hypotheses=[] if res is None else [(h.T_world_cam, h.weight) for h in res.hypotheses]))
        t6 = clock()
        if not keep:
            return
        for k, v in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t6 - t0), strict=True):
            self.parts[k].append(v * 1e3)
        if res is not None:
            for k, v in res.timings_ms.items():
                self.filter_parts.setdefault(k, []).append(v)

    def result(self) -> dict:
        self.rec.close()
        return {"engine": self.engine, "importance_factor": self.factor, "frames": len(self.parts["total"]),
                "stages": {k: stats(v) for k, v in self.parts.items()},
                "filter_parts": {k: stats(v) for k, v in self.filter_parts.items()}}


STAGES = ("frame", "backbone", "decoder", "critic", "filter", "recording", "total")


def run(engines: list[str], factors: list[int], frames: int, n: int, warmup: int = 10) -> list[dict]:
    """Every lane on every frame, the lanes' order rotated from frame to frame: a slow minute of the machine falls
    on all of them alike."""
    model = load_checkpoint(DEMO)
    seq = open_localize_sequence(f"{model.data_specs[0]}?frames={frames + warmup}&seed=7")
    with tempfile.TemporaryDirectory() as tmp:
        lanes = [Lane(e, k, model, Path(tmp)) for k in factors for e in engines]
        for i in range(frames + warmup):
            for j in range(len(lanes)):
                lanes[(i + j) % len(lanes)].frame(i, seq, n, keep=i >= warmup)
        return [lane.result() for lane in lanes]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--importance", type=int, nargs="+", default=[8], help="importance factors to run")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {cpu_model()}; ISA: {' '.join(isa_flags()) or '-'}; threads {args.threads}; torch {torch.__version__}")
    engines = ["torch"] + (["onnxruntime"] if onnxruntime_available() else [])
    rows = run(engines, args.importance, args.frames, args.samples)
    best = min(r["stages"]["total"]["median_ms"] for r in rows)
    names = list(rows[0]["stages"])
    print(f"\nthe demo's frame, {args.frames} frames after a warm-up, median ms (p95 of the whole frame):")
    print(f"  {'engine, importance':<24}" + "".join(f"{k:>11}" for k in names) + f"{'p95':>8}{'x best':>8}")
    for r in rows:
        s = r["stages"]
        print(f"  {r['engine'] + ', x' + str(r['importance_factor']):<24}"
              + "".join(f"{s[k]['median_ms']:>11.2f}" for k in names)
              + f"{s['total']['p95_ms']:>8.1f}{s['total']['median_ms'] / best:>8.2f}")
    fp = rows[0]["filter_parts"]
    print("\nthe filter update, by part (median ms; N 2000, M 1000): "
          + ", ".join(f"{k} {v['median_ms']:.2f}" for k, v in fp.items()))
    if args.json:
        write_json(args.json, {"cpu": cpu_model(), "isa": isa_flags(), "threads": args.threads, "rows": rows})
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
