"""Cost of recording a localization run: time per frame of ``log_frame`` and file size per frame.

Frames as the localize pipeline makes them: a 128x128 image, 1000 CVAE samples, 2000 weighted particles,
5 hypotheses, all scalars. Target: recording overhead <= 30 % of localize throughput (localize is about
10-20 ms per frame on the project's CPU), so a few ms per frame.

    .venv/bin/python benchmarks/bench_recording.py [--frames 300]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from reloc.visualization.recording_content import FrameLog, RecordingConfig
from reloc.visualization.recording_lifecycle import make_recorder
from sequences.base import Intrinsics


def make_frames(n: int, *, px: int, n_samples: int, n_particles: int, seed: int = 0) -> list[FrameLog]:
    rng = np.random.default_rng(seed)
    intr = Intrinsics(fx=px * 0.8, fy=px * 0.8, cx=px / 2, cy=px / 2, width=px, height=px)
    # A textured-looking image (JPEG size depends on content): smooth gradients plus noise.
    yy, xx = np.mgrid[0:px, 0:px]
    frames = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = [np.cos(i / 30), np.sin(i / 30), 0.0]
        img = np.stack([(xx * 2 + i) % 256, (yy * 2) % 256, (xx + yy) % 256], -1).astype(np.uint8)
        img = np.clip(img + rng.normal(0, 8, img.shape), 0, 255).astype(np.uint8)
        w = rng.random(n_particles)
        frames.append(FrameLog(
            index=i, timestamp=i / 15.0, image=img, intrinsics=intr, T_world_cam_gt=T, T_world_cam_est=T,
            samples_t_M3=rng.normal(0, 1, (n_samples, 3)), particles_t_N3=rng.normal(0, 1, (n_particles, 3)),
            particles_w_N=w, hypotheses=[(T, float(k + 1)) for k in range(5)], t_err_m=0.1, r_err_deg=2.0,
            ess=float(n_particles / 2), n_hypotheses=5, w_ratio=0.9, n_injected=0, events=[]))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--image-px", type=int, default=128)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--record-every", type=int, default=1, help="RecordingConfig.heavy_every")
    args = parser.parse_args()
    frames = make_frames(args.frames, px=args.image_px, n_samples=args.samples, n_particles=args.particles)

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.rrd"
        per_frame_s = []
        t_start, cpu_start = time.perf_counter(), time.process_time()
        rec = make_recorder(path, config=RecordingConfig(heavy_every=args.record_every))
        t_open = time.perf_counter() - t_start
        with rec:
            for f in frames:
                t0 = time.perf_counter()
                rec.log_frame(f)
                per_frame_s.append(time.perf_counter() - t0)
            t_close0 = time.perf_counter()
        t_close = time.perf_counter() - t_close0
        t_total = time.perf_counter() - t_start
        # All threads of this process, rerun's batcher and file writer included: the CPU taken from torch.
        cpu_total = time.process_time() - cpu_start
        size = path.stat().st_size

    null = make_recorder(None)
    t0 = time.perf_counter()
    for f in frames:
        null.log_frame(f)
    null_us = (time.perf_counter() - t0) / len(frames) * 1e6

    ms = np.array(per_frame_s) * 1e3
    print(f"heavy entities every {args.record_every} frame(s)")
    print(f"frames: {args.frames} x (image {args.image_px}x{args.image_px}, {args.samples} samples, "
          f"{args.particles} particles, 5 hypotheses)")
    print(f"log_frame per frame: median {statistics.median(ms):.2f} ms, mean {ms.mean():.2f} ms, "
          f"p95 {np.percentile(ms, 95):.2f} ms, max {ms.max():.2f} ms")
    print(f"open {t_open * 1e3:.1f} ms, close (flush + footer + rename) {t_close * 1e3:.1f} ms, "
          f"total per frame incl. open/close {t_total / len(frames) * 1e3:.2f} ms")
    print(f"CPU time per frame, all threads (batcher + writer included): {cpu_total / len(frames) * 1e3:.2f} ms")
    print(f"file: {size / 1e6:.2f} MB, {size / len(frames) / 1e3:.1f} kB per frame")
    print(f"NullRecorder.log_frame: {null_us:.2f} us per frame")
    cpu_ms = cpu_total / len(frames) * 1e3
    for budget_ms in (10.0, 20.0):
        print(f"overhead (CPU per frame) against a {budget_ms:.0f} ms localize step: "
              f"{cpu_ms / budget_ms * 100:.0f} %  (target <= 30 %)")


if __name__ == "__main__":
    main()
