"""End-to-end localization throughput, with and without a Rerun recording, and peak memory.

Runs ``reloc.localization.pipeline.localize`` over a synthetic ceiling sequence with a trained checkpoint (or the
oracle posterior), twice on the same frames: recording off (the NullRecorder) and recording to an .rrd.
Frames are rendered beforehand so only the localization itself is timed.

    .venv/bin/python benchmarks/bench_e2e.py --checkpoint runs/ceiling.pt [--frames 300] [--threads 2] \

"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import torch

from reloc.localization.pipeline import LocalizeConfig, localize
from reloc.localization.sources import open_sample_source
from reloc.visualization.recording import make_recorder
from sequences.base import Sequence
from sequences.synthetic import make_scene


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
    ap.add_argument("--checkpoint", default="oracle")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precision", default="auto")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    scene = make_scene("ceiling")
    seq = Prerendered(scene.sequence(args.frames, seed=4242, kidnap_at=args.frames // 2))
    cfg = LocalizeConfig()
    rows = []
    for label in ("recording off", "recording on"):
        samples, _ = open_sample_source(
            args.checkpoint, n=cfg.n_samples, seed=0, device="cpu", precision=args.precision
        )
        with tempfile.TemporaryDirectory() as tmp:
            rrd = Path(tmp) / "run.rrd" if label == "recording on" else None
            t0 = time.perf_counter()
            with make_recorder(rrd) as rec:
                result = localize(seq, samples, cfg, recorder=rec, progress=False)
            wall = time.perf_counter() - t0
            size = rrd.stat().st_size if rrd else 0
        rows.append(
            (label, wall / len(seq) * 1e3, len(seq) / wall, size / len(seq) / 1e3, result.metrics["converged_frame"])
        )
    print(
        f"checkpoint {args.checkpoint}, {args.frames} frames, {args.threads} threads, "
        f"M = {cfg.n_samples}, N = {cfg.filter.n_particles}"
    )
    print(f"{'':<14} {'ms/frame':>9} {'frames/s':>9} {'kB/frame':>9}")
    for label, ms, fps, kb, _ in rows:
        print(f"{label:<14} {ms:>9.1f} {fps:>9.1f} {kb:>9.1f}")
    overhead = rows[1][1] / rows[0][1] - 1
    print(
        f"recording overhead: {overhead:.0%} of the time per frame "
        f"(throughput {rows[1][2] / rows[0][2]:.0%} of recording off)"
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {peak:.0f} MB (includes {len(seq)} pre-rendered frames)")
    # Same frames, same samples: the two runs must localize alike.
    assert rows[0][4] == rows[1][4], "recording changed the result"


if __name__ == "__main__":
    main()
