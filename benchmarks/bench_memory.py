"""Memory of a long ``reloc localize`` run: the process's RSS at checkpoints, and how much it grows per frame.

    .venv/bin/python benchmarks/bench_memory.py [--frames 10000] [--every 1000] [--checkpoint oracle|CKPT]
        [--scene ceiling] [--particles 2000] [--samples 1000] [--variants plain,recording]

Each variant runs in a fresh process: ``reloc localize`` itself (the command's code path: the JSON's rows
streamed to disk, the TUM trajectory, and for ``recording`` an .rrd) on ``synthetic:SCENE?frames=N&seed=1``,
written to a temporary folder. The sample source (``oracle``, the scene's exact posterior, for speed; or a
checkpoint, e.g. the shipped ``reloc/assets/demo_ceiling.pt``) is wrapped to read the process's RSS and peak RSS
every ``--every`` frames (``VmRSS`` / ``VmHWM`` of ``/proc/self/status``; ``ru_maxrss`` for the peak where there is
no ``/proc``). Printed per variant: each checkpoint's RSS and peak; the peak's growth per frame from the first
checkpoint past a fifth of the run (the start's one-off allocations behind it) to the last; and the peak after
the run (its end: the metrics, and the outputs written). What a run keeps per frame by design: compact float
arrays, about 0.6 KB a frame (poses, errors, the odometry applied; the synthetic sequence's own poses and
odometry), all allocated when the run starts, so the growth between checkpoints is what leaks into the run's
length.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def memory_kb() -> tuple[int | None, int]:
    """(RSS, peak RSS) of this process in kB."""
    rss = peak = None
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    peak = int(line.split()[1])
    except OSError:
        pass
    if peak is None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux
    return rss, peak


class Checkpoints:
    """A sample source that reports the memory every ``every`` frames (on stdout, one JSON line each)."""

    def __init__(self, src, every: int):
        self.src, self.every = src, every

    def __getattr__(self, name):  # confidence, model, importance_factor: the source's own
        return getattr(self.src, name)

    def __call__(self, i, frame):
        if i % self.every == 0:
            rss, peak = memory_kb()
            print("CHECKPOINT " + json.dumps({"frame": i, "rss_kb": rss, "peak_kb": peak}), flush=True)
        return self.src(i, frame)


def child(argv: list[str], every: int) -> int:
    """Run ``reloc localize argv`` in this process, its sample source wrapped by ``Checkpoints``."""
    import reloc.localization.sources as sources
    from reloc.cli import main

    opened = sources.open_sample_source

    def wrapped(*args, **kwargs):
        src, model = opened(*args, **kwargs)
        return Checkpoints(src, every), model

    sources.open_sample_source = wrapped
    rc = main(["localize", *argv])
    rss, peak = memory_kb()
    print("END " + json.dumps({"rss_kb": rss, "peak_kb": peak}), flush=True)
    return rc


def run_variant(args, recording: bool, out: Path) -> dict:
    spec = f"synthetic:{args.scene}?frames={args.frames}&seed=1"
    argv = ["--checkpoint", args.checkpoint, "--sequence", spec, "--particles", str(args.particles),
            "--samples", str(args.samples), "--device", "cpu", "--no-progress", "--overwrite",
            "--json", str(out / "run.json"), "--tum", str(out / "run.tum")]
    if recording:
        argv += ["--rrd", str(out / "run.rrd")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(argv), "--every", str(args.every)],
                          capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"the run failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    checks = [json.loads(line.split(" ", 1)[1]) for line in proc.stdout.splitlines() if line.startswith("CHECKPOINT ")]
    end = next(json.loads(line.split(" ", 1)[1]) for line in proc.stdout.splitlines() if line.startswith("END "))
    sizes = {p.name: p.stat().st_size for p in out.iterdir()}
    return {"checkpoints": checks, "end": end, "output_bytes": sizes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--every", type=int, default=1000)
    ap.add_argument("--checkpoint", default="oracle", help="oracle, or a checkpoint (reloc/assets/demo_ceiling.pt)")
    ap.add_argument("--scene", default="ceiling")
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--variants", default="plain,recording", help="comma-separated: plain, recording")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        raise SystemExit(child(json.loads(args.child), args.every))

    from reloc.outputs import cpu_model, provenance, write_json

    print(f"CPU: {cpu_model()}; {args.frames} frames of synthetic:{args.scene}, checkpoint {args.checkpoint}, "
          f"N = {args.particles}, M = {args.samples}")
    report = {"args": vars(args) | {"json": None}, "variants": {}, "provenance": provenance()}
    for variant in args.variants.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            res = run_variant(args, variant == "recording", Path(tmp))
        checks, end = res["checkpoints"], res["end"]
        print(f"\n{variant}: {'frame':>7} {'RSS MB':>9} {'peak MB':>9}")
        for c in checks:
            print(f"{'':<{len(variant) + 1}} {c['frame']:>7} {c['rss_kb'] / 1e3:>9.1f} {c['peak_kb'] / 1e3:>9.1f}")
        # From the first checkpoint past a fifth of the run (the start's one-off allocations behind it).
        first = next(c for c in checks if c["frame"] >= min(max(args.every, args.frames // 5), checks[-1]["frame"]))
        last = checks[-1]
        frames = max(last["frame"] - first["frame"], 1)
        growth = (last["peak_kb"] - first["peak_kb"]) * 1024 / frames
        print(f"{'':<{len(variant) + 1}} {'end':>7} {end['rss_kb'] / 1e3:>9.1f} {end['peak_kb'] / 1e3:>9.1f}")
        print(f"  peak growth from frame {first['frame']} to {last['frame']}: {growth:.0f} B/frame; "
              f"the end's peak {(end['peak_kb'] - last['peak_kb']) / 1e3:+.1f} MB over the last checkpoint's; "
              "outputs " + ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in sorted(res["output_bytes"].items())))
        report["variants"][variant] = {**res, "peak_growth_bytes_per_frame": growth}
    if args.json is not None:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
