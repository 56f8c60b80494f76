"""Bounded memory: a `reloc localize` run holds compact arrays per frame and nothing that grows faster (its JSON
rows go to disk as they come, no sample is cached), so its peak RSS stops growing once the run is under way."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]

# Runs `reloc localize` in a fresh process and, through its sample source, reads the peak RSS (VmHWM) at frames
# 250 and 450, then the memory Python has allocated and not freed at frames 500 and the last (tracemalloc, after
# a garbage collection: exact, where the RSS hides what fills memory freed earlier); and the peak RSS once more
# after the run (the metrics at its end, the JSON written).
SCRIPT = r"""
import gc, json, sys, tracemalloc
import reloc.localization.sources as sources
from reloc.cli import main

def peak_kb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])

FRAMES = int(sys.argv[1])
RSS_AT, TRACE_FROM, TRACED_AT = (250, 450), 450, (500, FRAMES - 1)
marks = {}
opened = sources.open_sample_source

class Watched:
    def __init__(self, src):
        self.src = src
    def __call__(self, i, frame):
        if i in RSS_AT:
            marks[f"peak_kb {i}"] = peak_kb()
        if i == TRACE_FROM:  # after the RSS readings: tracing holds memory of its own
            tracemalloc.start()
        if i in TRACED_AT:
            gc.collect()
            marks[f"traced_b {i}"] = tracemalloc.get_traced_memory()[0]
        return self.src(i, frame)

def wrapped(*args, **kwargs):
    src, model = opened(*args, **kwargs)
    return Watched(src), model

sources.open_sample_source = wrapped
rc = main(["localize", "--checkpoint", "oracle", "--sequence", f"synthetic:colors?frames={FRAMES}&seed=1",
           "--particles", "100", "--samples", "50", "--no-progress", "--json", sys.argv[2], "--tum", sys.argv[3]])
print(json.dumps({"rc": rc, "marks": marks, "end_peak_kb": peak_kb()}))
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the peak RSS from /proc")
def test_a_long_run_does_not_grow_with_its_length(tmp_path):
    frames = 700
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    args = [str(frames), str(tmp_path / "m.json"), str(tmp_path / "m.tum")]
    proc = subprocess.run([sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, env=env, cwd=ROOT,
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["rc"] == 0
    marks = out["marks"]
    # What is kept per frame was allocated when the run started (compact arrays); past the start, the peak RSS
    # stays put and Python holds no more per frame than a few bounded stores (six particle snapshots, an event
    # now and then). Keeping each frame's JSON row in memory, as a run did before, holds about 3.2 KB a frame
    # more here (traced).
    rss = (marks["peak_kb 450"] - marks["peak_kb 250"]) * 1024 / 200
    assert rss < 1024, f"peak RSS grew by {rss:.0f} B per frame"
    traced = (marks[f"traced_b {frames - 1}"] - marks["traced_b 500"]) / (frames - 1 - 500)
    assert traced < 1024, f"{traced:.0f} B per frame still allocated"
    # The end (metrics over the compact arrays, the rows copied into the JSON) adds little; writing the JSON from
    # rows held in memory took 15 MB more here.
    assert (out["end_peak_kb"] - marks["peak_kb 450"]) * 1024 < 2048 * frames
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["frames"] == frames and len(m["per_frame"]) == frames


def test_a_sample_source_keeps_the_last_frame_only_unless_asked_to_cache():
    import numpy as np

    from reloc.localization.sources import open_sample_source
    from sequences.synthetic import make_scene

    seq = make_scene("ceiling").sequence(3, seed=1)
    frames = [seq[i] for i in range(3)]
    plain, model = open_sample_source("reloc/assets/demo_ceiling.pt", n=8, seed=0, device="cpu")
    first = [plain(i, f) for i, f in enumerate(frames)]
    assert plain._cache is None  # a run holds the last frame's samples only
    assert plain(2, frames[2]) is first[2]  # the same frame asked again: the same samples
    cached, _ = open_sample_source("reloc/assets/demo_ceiling.pt", n=8, seed=0, model=model, cache=True)
    again = [cached(i, f) for i, f in enumerate(frames)]
    assert sorted(cached._cache) == [0, 1, 2]
    # Replayed (reloc kidnap runs each frame once per proposal): the very same measurements, whatever the order.
    for i in (2, 0, 1):
        R, t = cached(i, frames[i])
        assert R is again[i][0] and np.array_equal(t, first[i][1])
