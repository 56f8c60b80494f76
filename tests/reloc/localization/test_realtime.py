"""Real-time mode: a recording played at its stamps, frames dropped while the filter is busy, the odometry across
them composed exactly, and the latencies reported."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from filter import FilterConfig
from reloc.cli import main
from reloc.errors import InputError
from reloc.localization.pipeline import LocalizeConfig, OracleSamples, localize
from reloc.localization.realtime import OdometrySpan, RealtimePlayer
from reloc_io.settings import updated
from sequences.base import Frame, Intrinsics, Sequence, SequenceView
from sequences.geometry import invert_T
from sequences.odometry import OdometryNoise
from sequences.synthetic import make_scene
from sequences.tum import read_tum

EXACT = OdometryNoise(0.0, 0.0, 0.0, 0.0)  # odometry increments that are the true relative poses
CFG = LocalizeConfig(n_samples=100, filter=FilterConfig(n_particles=200))


class Slow:
    """A sample source that takes ``delay_s`` a frame: a filter slower than the camera."""

    def __init__(self, src, delay_s: float):
        self.src, self.delay_s = src, delay_s

    def __call__(self, i, frame):
        time.sleep(self.delay_s)
        return self.src(i, frame)


class Gapped(SequenceView):
    """``src`` (exact odometry) with no odometry on frames ``a..b``; frame b + 1 reports the motion since a - 1,
    as a recording whose odometry stalled does (``frame.flags["odometry_from"]``)."""

    def __init__(self, src: Sequence, a: int, b: int):
        self.src, self.a, self.b, self.name = src, a, b, src.name

    def __len__(self):
        return len(self.src)

    @property
    def poses_N44(self):
        return self.src.poses_N44

    def _load(self, i):
        frame = self.src[i]
        P = self.src.poses_N44
        if self.a <= i <= self.b:
            return replace(frame, T_prev_cur=None, flags={**frame.flags, "odometry_gap": True})
        if i == self.b + 1:
            return replace(frame, T_prev_cur=invert_T(P[self.a - 1]) @ P[i],
                           flags={**frame.flags, "odometry_from": self.a - 1})
        return frame


@pytest.fixture(autouse=True, scope="module")
def warm_filter():
    """The filter's compiled loops loaded before any timed run (the first frame of a process loads them)."""
    localize(make_scene("colors").sequence(3, seed=0), OracleSamples(100, seed=0), CFG, progress=False)


def _offline_and_realtime(seq, cfg, samples_rt):
    offline = localize(seq, OracleSamples(100, seed=0), cfg, progress=False)
    realtime = localize(seq, samples_rt, updated(cfg, realtime=True), progress=False)
    return offline, realtime


def test_a_filter_faster_than_the_camera_drops_nothing_and_matches_the_offline_run():
    seq = make_scene("colors").sequence(24, seed=1, rate_hz=12.0)
    offline, rt = _offline_and_realtime(seq, CFG, OracleSamples(100, seed=0))
    r = rt.metrics["realtime"]
    assert r["frames_dropped"] == 0 and r["frames_processed"] == r["frames_released"] == 24
    assert rt.processed_N.all()
    # The same frames with the same measurements: the same estimates, frame for frame.
    assert np.array_equal(rt.T_est_N44, offline.T_est_N44)
    assert np.array_equal(rt.odometry_N44, offline.odometry_N44, equal_nan=True)
    timing = {"seconds_per_frame", "first_frame_seconds", "startup_seconds", "realtime", "per_frame"}
    assert {k: v for k, v in rt.metrics.items() if k not in timing} == \
        {k: v for k, v in offline.metrics.items() if k not in timing}
    rows = rt.metrics["per_frame"]
    assert [row["frame"] for row in rows] == list(range(24)) and all(row["dropped_before"] == 0 for row in rows)
    for a, b in zip(rows, offline.metrics["per_frame"], strict=True):
        assert {k: v for k, v in a.items() if k not in ("frame", "latency_ms", "dropped_before")} == b
    # The latency of every frame, from its release to the end of its update; the first one apart.
    assert r["first_frame_latency_ms"] > 0 and 0 < r["latency_ms"]["p50_ms"] <= r["latency_ms"]["max_ms"]
    assert r["latency_ms"]["p50_ms"] <= r["latency_ms"]["p95_ms"] <= r["latency_ms"]["p99_ms"]
    assert r["recording_seconds"] == pytest.approx(23 / 12.0)
    assert 0 < r["realtime_factor"] < 1


def test_a_slow_filter_drops_frames_and_composes_their_odometry_exactly():
    seq = make_scene("ceiling").sequence(45, seed=3, rate_hz=50.0, noise=EXACT)
    res = localize(seq, Slow(OracleSamples(100, seed=0), 0.045), updated(CFG, realtime=True), progress=False)
    r = res.metrics["realtime"]
    done = np.flatnonzero(res.processed_N)
    assert r["frames_dropped"] > 10 and r["frames_processed"] + r["frames_dropped"] == 45 == r["frames_released"]
    assert r["frames_processed"] == len(done) == len(res.metrics["per_frame"])
    assert done[-1] == 44  # the last frame released is always processed
    # Dropped frames have no estimate and no row; each row says how many were dropped before it.
    assert np.all(np.isnan(res.T_est_N44[~res.processed_N]))
    assert np.all(np.isfinite(res.T_est_N44[res.processed_N]))
    rows = res.metrics["per_frame"]
    assert [row["frame"] for row in rows] == done.tolist()
    assert [row["dropped_before"] for row in rows[1:]] == (np.diff(done) - 1).tolist()
    P = seq.poses_N44
    incs = [seq[i].T_prev_cur for i in range(45)]
    for p, c in zip(done[:-1], done[1:], strict=True):
        applied = res.odometry_N44[c]
        assert res.odometry_from_N[c] == p
        # The product of the skipped frames' increments, in order (bit for bit), and the true relative pose.
        product = incs[p + 1]
        for k in range(p + 2, c + 1):
            product = product @ incs[k]
        assert np.array_equal(applied, product)
        assert np.allclose(applied, invert_T(P[p]) @ P[c], atol=1e-9)
    assert res.metrics["frames_without_odometry"] == 0


def test_the_motion_over_an_odometry_gap_is_applied_once_across_dropped_frames():
    src = make_scene("ceiling").sequence(50, seed=4, rate_hz=50.0, noise=EXACT)
    gap = range(14, 28)
    seq = Gapped(src, gap.start, gap.stop - 1)
    res = localize(seq, Slow(OracleSamples(100, seed=0), 0.045), updated(CFG, realtime=True), progress=False)
    done = np.flatnonzero(res.processed_N)
    P = seq.poses_N44
    assert res.metrics["realtime"]["frames_dropped"] > 0
    assert any(p < gap.stop <= c for p, c in zip(done[:-1], done[1:], strict=True))  # one span ends the gap
    without = 0
    for p, c in zip(done[:-1], done[1:], strict=True):
        applied, start = res.odometry_N44[c], res.odometry_from_N[c]
        with_odometry = [k for k in range(p + 1, c + 1) if k not in gap]
        if not with_odometry:  # every frame since the one processed before is in the gap: predicted without
            assert np.all(np.isnan(applied))
            without += 1
            continue
        # The increments there were, composed: the true motion from where the first starts (the last frame
        # before the gap, for the one that ends it) to the last frame that had one.
        assert start == (gap.start - 1 if with_odometry[0] == gap.stop else p)
        assert np.allclose(applied, invert_T(P[start]) @ P[with_odometry[-1]], atol=1e-9)
    assert res.metrics["frames_without_odometry"] == without


def test_the_cli_reports_real_time_figures_and_writes_only_processed_frames(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:colors?frames=40&rate_hz=15",
               "--realtime", "--realtime-speed", "8", "--particles", "200", "--samples", "100", "--no-progress",
               "--json", f"{out}.json", "--tum", f"{out}.tum", "--figure", f"{out}.png"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "frames processed / dropped" in printed and "latency p50 / p95 / p99 / max" in printed
    assert "real-time factor" in printed and "first frame latency" in printed
    m = json.loads(out.with_suffix(".json").read_text())
    r = m["realtime"]
    assert r["speed"] == 8 and r["frames_processed"] + r["frames_dropped"] == m["frames"] == 40
    assert len(m["per_frame"]) == r["frames_processed"]
    stamps, _ = read_tum(f"{out}.tum")
    assert np.allclose(stamps, [row["timestamp"] for row in m["per_frame"]], atol=1e-6)
    cfg = json.loads((tmp_path / "run.config.json").read_text())
    assert cfg["localize"]["realtime"] is True and cfg["localize"]["realtime_speed"] == 8
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_the_offline_summary_reports_the_first_frame(tmp_path, capsys):
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:colors?frames=5", "--particles", "100",
               "--samples", "50", "--no-progress", "--json", str(tmp_path / "m.json")])
    assert rc == 0 and "first frame (ms)" in capsys.readouterr().out
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["first_frame_seconds"] > 0 and "realtime" not in m and "frame" not in m["per_frame"][0]


def test_realtime_speed_is_checked(tmp_path, capsys):
    with pytest.raises(InputError, match=r"\[realtime_speed\]: expected a number > 0"):
        LocalizeConfig(realtime=True, realtime_speed=0)
    rc = main(["localize", "--checkpoint", "oracle", "--sequence", "synthetic:colors?frames=5",
               "--realtime-speed", "2", "--json", str(tmp_path / "m.json")])
    assert rc == 2 and "--realtime-speed goes with --realtime" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


# --- the player alone --------------------------------------------------------------------------------------


class Tiny(Sequence):
    """``n`` frames at ``rate_hz``, each moving 1 cm along x; frame ``bad`` fails to decode."""

    name = "tiny"

    def __init__(self, n: int, rate_hz: float, bad: int | None = None):
        self.n, self.rate, self.bad = n, rate_hz, bad

    def __len__(self):
        return self.n

    @property
    def poses_N44(self):
        P = np.tile(np.eye(4), (self.n, 1, 1))
        P[:, 0, 3] = 0.01 * np.arange(self.n)
        return P

    def _load(self, i):
        if i == self.bad:
            raise InputError(f"frame {i}: corrupt image")
        step = np.eye(4)
        step[0, 3] = 0.01
        return Frame(image=np.zeros((2, 2, 3), np.uint8), T_world_cam=self.poses_N44[i], timestamp=i / self.rate,
                     intrinsics=Intrinsics(1, 1, 1, 1, 2, 2), index=i, T_prev_cur=None if i == 0 else step)


def test_the_player_hands_over_the_newest_frame_with_the_motion_since_the_last_one_taken():
    with RealtimePlayer(Tiny(30, 200.0), 30) as player:
        taken = []
        for item in player:
            taken.append(item)
            time.sleep(0.012)  # about two frame periods: the frames between are dropped
    idx = [t.index for t in taken]
    assert idx[0] == 0 and idx[-1] == 29 and player.dropped == 30 - len(taken) > 0
    for prev, item in zip(taken[:-1], taken[1:], strict=True):
        assert item.span.frames == item.index - prev.index
        assert item.span.start == prev.index and item.span.T[0, 3] == pytest.approx(0.01 * item.span.frames)
    assert all(t.released_s is not None for t in taken)


def test_the_player_raises_a_readers_error_after_the_frames_before_it():
    with RealtimePlayer(Tiny(10, 1000.0, bad=4), 10) as player:
        got = []
        with pytest.raises(InputError, match="frame 4: corrupt image"):
            for item in player:
                got.append(item.index)
    assert got and max(got) <= 3


def test_leaving_the_player_early_stops_its_threads():
    before = threading.active_count()
    with RealtimePlayer(Tiny(1000, 50.0), 1000) as player:
        player.take()
    time.sleep(0.2)
    assert threading.active_count() <= before


def test_an_odometry_span_composes_in_order_and_keeps_the_gap_semantics():
    def frame(i, T=None, **flags):
        return Frame(image=None, T_world_cam=None, timestamp=float(i), intrinsics=None, index=i, T_prev_cur=T,
                     flags=flags)

    a, b = np.eye(4), np.eye(4)
    a[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 deg about z
    b[0, 3] = 1.0
    span = OdometrySpan()
    span.add(5, frame(5, None))  # a gap frame: no increment
    assert span.T is None and span.start == 4
    span.add(6, frame(6, a, odometry_from=3))  # the motion since frame 3, reported after the gap
    span.add(7, frame(7, b))
    assert span.start == 3 and span.frames == 3 and np.array_equal(span.T, a @ b)
    assert not np.array_equal(a @ b, b @ a)


def test_warm_up_leaves_the_run_as_it_was_and_builds_what_the_first_frame_would():
    import torch

    from reloc.config import ModelConfig
    from reloc.inference import sampling
    from reloc.localization.pipeline import SampleSource, warm_up
    from reloc.models import build_model
    from reloc.models.base import PoseNormalization

    cfg = ModelConfig(backbone="resnet10", base_width=8, image_size=32, resize_size=32, hidden_dim=32,
                      embed_dim=32, decoder_depth=2, encoder_depth=2)
    torch.manual_seed(0)
    model = build_model("cvae", cfg, PoseNormalization.from_positions(np.zeros((2, 3)))).eval()
    seq = make_scene("ceiling").sequence(2, seed=3)
    cold, warm = SampleSource(model, 50, seed=4), SampleSource(model, 50, seed=4)
    state = warm.generator.get_state().clone()
    assert warm_up(warm, CFG.filter_config()) > 0
    assert torch.equal(warm.generator.get_state(), state)  # its own generator: the run's is untouched
    assert model in sampling._inference_copies  # the fast inference copy is built before the first frame
    assert warm.warm_up() is warm.warm_up()  # drawn once: a source serving several runs is warm after the first
    for a, b in zip(cold(0, seq[0]), warm(0, seq[0]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_localize_reports_the_start_up_apart_from_the_first_frame():
    seq = make_scene("ceiling").sequence(6, seed=3)
    m = localize(seq, OracleSamples(100, seed=0), CFG, progress=False).metrics
    assert m["startup_seconds"] > 0 and m["first_frame_seconds"] > 0
