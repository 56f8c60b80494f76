"""End-to-end localization throughput, recording off and on (every frame, and every N-th frame), and peak memory.

Runs ``reloc.localization.pipeline.localize`` over the demo's ceiling sequence (seed 2040, kidnapped at frame
150) with the shipped demo checkpoint (or any checkpoint, or the oracle posterior): recording off (the
NullRecorder), recording every frame to an .rrd, and recording with the heavy entities every ``--record-every``
frames; the variants interleaved over ``--rounds`` rounds, so drift of a shared machine hits them alike.
Frames are rendered beforehand so only the localization itself is timed.

    .venv/bin/python benchmarks/bench_e2e.py [--checkpoint reloc/assets/demo_ceiling.pt] [--frames 300]
        [--rounds 3] [--record-every 5] [--engine auto] [--threads 2]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

import torch

from reloc.inference.engines import ENGINES, set_default_engine
from reloc.localization.pipeline import LocalizeConfig, localize
from reloc.localization.sources import open_sample_source
from reloc.outputs import cpu_model
from reloc.visualization.recording_content import RecordingConfig
from reloc.visualization.recording_lifecycle import make_recorder
from sequences.base import Sequence
from sequences.synthetic import make_scene

DEMO_CHECKPOINT = Path(__file__).resolve().parents[1] / "reloc" / "assets" / "demo_ceiling.pt"




class Prerendered(Sequence):
    """A synthetic sequence with every frame rendered once up front."""

    def __init__(self, seq):
        self.scene, self.name, self.format = seq.scene, seq.name, seq.format
        self._frames = list(seq)
        self._poses = seq.poses_N44

    @property
    def intrinsics(self):
        return self.scene.intrinsics

    def __len__(self):
        return len(self._frames)

    def _load(self, i):
        return self._frames[i]

    @property
    def poses_N44(self):
        return self._poses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(DEMO_CHECKPOINT))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--sequence-seed", type=int, default=2040)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--record-every", type=int, default=5)
    ap.add_argument("--engine", choices=ENGINES, default="auto")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", default="auto")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    set_default_engine(args.engine)
    scene = make_scene("ceiling")
    seq = Prerendered(scene.sequence(args.frames, seed=args.sequence_seed, kidnap_at=args.frames // 2))
    cfg = LocalizeConfig()
    variants = {"recording off": None, "recording on": RecordingConfig(),
                f"on, heavy every {args.record_every}": RecordingConfig(heavy_every=args.record_every)}
    times: dict[str, list[float]] = {k: [] for k in variants}
    sizes: dict[str, float] = {}
    converged = set()
    warm, model = open_sample_source(args.checkpoint, n=cfg.n_samples, seed=0, device="cpu",
                                     precision=args.precision)
    localize(seq, warm, cfg, progress=False, max_frames=10)  # compiles the filter's kernels; not timed
    for _ in range(args.rounds):
        for label, rcfg in variants.items():
            # A fresh source per run (same seed, same samples) on the model loaded once.
            samples, _ = open_sample_source(args.checkpoint, n=cfg.n_samples, seed=0, device="cpu",
                                            precision=args.precision, model=model)
            with tempfile.TemporaryDirectory() as tmp:
                rrd = Path(tmp) / "run.rrd" if rcfg is not None else None
                t0 = time.perf_counter()
                with make_recorder(rrd, config=rcfg) as rec:
                    result = localize(seq, samples, cfg, recorder=rec, progress=False)
                times[label].append((time.perf_counter() - t0) / len(seq) * 1e3)
                sizes[label] = rrd.stat().st_size / len(seq) / 1e3 if rrd else 0.0
            converged.add((result.metrics["converged_frame"], result.metrics["ate_rmse_m"]))
    print(f"CPU: {cpu_model()}; checkpoint {args.checkpoint}, engine {args.engine}, {args.frames} frames, "
          f"{args.threads} threads, M = {cfg.n_samples}, N = {cfg.filter.n_particles}, {args.rounds} rounds")
    print(f"{'':<24} {'ms/frame (median, min-max)':>28} {'kB/frame':>9} {'cost':>7}")
    base = statistics.median(times["recording off"])
    for label, ms in times.items():
        med = statistics.median(ms)
        print(f"{label:<24} {med:>12.1f} ({min(ms):.1f}-{max(ms):.1f}) {'':>6} {sizes[label]:>9.1f} "
              f"{med / base - 1:>+7.0%}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak:.0f} MB (includes {len(seq)} pre-rendered frames)")
    # Same frames, same samples: every variant must localize alike.
    assert len(converged) == 1, f"recording changed the result: {converged}"


if __name__ == "__main__":
    main()
