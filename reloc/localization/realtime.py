"""Real-time playback of a recording: frames released at their own stamps, the filter taking the newest.

A robot's camera does not wait for its localizer. ``RealtimePlayer`` plays a sequence as the camera delivered
it: a reader thread reads and decodes frames ahead into a small bounded queue, and a clock thread releases each
at its stamp (``first release + (stamp - first stamp) / speed``) into a one-frame mailbox. ``take()`` returns
the newest frame released. A frame released while an earlier one still waits in the mailbox (the filter was
busy with the one before) replaces it: the earlier one is dropped and counted. Its odometry is not lost: every
frame released adds its increment to the mailbox's ``OdometrySpan``, which travels with the frame taken and is
the motion since the frame taken before it (see ``OdometrySpan``).

Dropped frames are never localized: they have no estimate, no per-frame row and no message in the outputs
(``docs/filter.md``, real-time mode).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from sequences.base import Frame, Sequence


@dataclass
class OdometrySpan:
    """The odometry of the frames released since the frame last taken (those dropped, then the one taken).

    ``T``: the product, in order, of their increments ``T_prev_cur`` that are not None (None: no frame of the
    span had odometry: the filter predicts as over a gap, with the time elapsed). This is what the filter would
    have applied frame by frame: it moves its belief by each increment in turn, the frames of an odometry gap
    leaving it where it was (``frame.flags["odometry_from"]``: after a gap, the first increment is the motion since
    the last frame that had odometry, applied once). ``start``: the frame the product starts from (the
    ``odometry_from`` of its first increment; of the newest frame when there is none). ``kidnapped``: a frame of
    the span was flagged as a kidnapping. ``frames``: how many frames the span holds (1: none was dropped).
    """

    T: np.ndarray | None = None
    start: int = -1
    kidnapped: bool = False
    frames: int = 0

    def add(self, index: int, frame: Frame) -> None:
        inc = frame.T_prev_cur
        start = int(frame.flags.get("odometry_from", index - 1))
        if inc is not None:
            if self.T is None:
                self.T, self.start = inc, start  # as given: one frame's span is the frame's own increment
            else:
                self.T = self.T @ inc  # a new array: the frames' own increments are never written to
        elif self.T is None:
            self.start = start
        self.kidnapped = self.kidnapped or bool(frame.kidnapped)
        self.frames += 1

    @staticmethod
    def of(index: int, frame: Frame) -> OdometrySpan:
        span = OdometrySpan()
        span.add(index, frame)
        return span


@dataclass
class Taken:
    """A frame handed to the filter: its index, the frame, when it was released (``time.perf_counter``; None
    outside real-time playback) and the odometry since the frame taken before it."""

    index: int
    frame: Frame
    released_s: float | None
    span: OdometrySpan = field(default_factory=OdometrySpan)


def every_frame(seq: Sequence, n: int) -> Iterator[Taken]:
    """The frames in order, each taken as it is read (the default, offline mode)."""
    for i in range(n):
        frame = seq[i]
        yield Taken(i, frame, None, OdometrySpan.of(i, frame))


_END = object()


class _Failed:
    def __init__(self, exc: BaseException):
        self.exc = exc


class RealtimePlayer:
    """Plays the first ``n`` frames of ``seq`` at their stamps, ``speed`` times as fast as recorded.

    Use as a context manager (the threads stop on leaving it, also by an exception or Ctrl-C) and iterate, or
    call ``take()``: the newest released frame (blocking until one is), None after the last. ``read_ahead``:
    how many decoded frames the reader may hold ahead of the clock. A reader's error (a corrupt frame) is
    raised by ``take()`` once the frames released before it are taken.
    """

    def __init__(self, seq: Sequence, n: int, *, speed: float = 1.0, read_ahead: int = 4,
                 clock: Callable[[], float] = time.perf_counter):
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed: expected a number > 0, got {speed!r}")
        self.seq, self.n, self.speed, self.clock = seq, n, float(speed), clock
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(read_ahead)))
        self._cond = threading.Condition()
        self._slot: tuple[int, Frame, float] | None = None
        self._span = OdometrySpan()
        self._done = False
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._read, name="realtime-reader", daemon=True),
                         threading.Thread(target=self._release, name="realtime-clock", daemon=True)]
        self.released = 0  # frames released so far
        self.dropped = 0  # of them, replaced in the mailbox by a newer one before they were taken
        self.first_release_s: float | None = None
        self.last_release_s: float | None = None
        self.first_stamp: float | None = None  # of the frames released
        self.last_stamp: float | None = None
        self.max_release_lag_s = 0.0  # the latest any frame was released after its stamp's time (a slow reader)

    # - the consumer's side -

    def __enter__(self) -> RealtimePlayer:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=1.0)  # a reader inside a long decode is a daemon: it ends with the process

    def __iter__(self) -> Iterator[Taken]:
        while (item := self.take()) is not None:
            yield item

    def take(self) -> Taken | None:
        with self._cond:
            while self._slot is None and not self._done and self._error is None:
                self._cond.wait(0.1)  # a timeout: Ctrl-C reaches the waiting thread
            if self._slot is None:
                if self._error is not None:
                    raise self._error
                return None
            (index, frame, released), span = self._slot, self._span
            self._slot, self._span = None, OdometrySpan()
        return Taken(index, frame, released, span)

    # - the threads -

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _read(self) -> None:
        try:
            for i in range(self.n):
                if self._stop.is_set() or not self._put((i, self.seq[i])):
                    return
            self._put(_END)
        except BaseException as exc:  # handed to the consumer, which raises it
            self._put(_Failed(exc))

    def _release(self) -> None:
        t0 = stamp0 = None
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is _END or isinstance(item, _Failed):
                with self._cond:
                    self._done = item is _END
                    self._error = item.exc if isinstance(item, _Failed) else None
                    self._cond.notify_all()
                return
            index, frame = item
            stamp = float(frame.timestamp)
            if t0 is None:  # the clock starts with the first frame decoded
                t0, stamp0 = self.clock(), stamp
            due = t0 + (stamp - stamp0) / self.speed if math.isfinite(stamp) else self.clock()
            while (wait := due - self.clock()) > 0:
                if self._stop.wait(min(wait, 0.05)):
                    return
            now = self.clock()
            with self._cond:
                if self._slot is not None:
                    self.dropped += 1
                self._slot = (index, frame, now)
                self._span.add(index, frame)
                self.released += 1
                if self.first_release_s is None:
                    self.first_release_s, self.first_stamp = now, stamp
                self.last_release_s, self.last_stamp = now, stamp
                self.max_release_lag_s = max(self.max_release_lag_s, now - due)
                self._cond.notify_all()


def realtime_report(player: RealtimePlayer, latency_P: np.ndarray, busy_s: float, processed: int) -> dict:
    """What ``metrics["realtime"]`` says of a real-time run: ``latency_P``, each processed frame's seconds from
    its release to the end of its filter update, in order; ``busy_s``: the seconds the processed frames took
    (from taking each to being ready for the next: sampling, the filter, the outputs)."""
    span = (player.last_stamp - player.first_stamp) if player.first_stamp is not None else 0.0
    recording_s = float(span) if math.isfinite(span) else 0.0
    return {
        "speed": player.speed,
        "frames_released": player.released,
        "frames_processed": int(processed),
        "frames_dropped": player.dropped,
        # Release -> end of the filter update, over the frames processed after the first; the first apart (it
        # seeds the filter and loads the compiled loops).
        "latency_ms": latency_summary(latency_P[1:]),
        "first_frame_latency_ms": round(float(latency_P[0]) * 1e3, 3) if len(latency_P) else None,
        "recording_seconds": recording_s,  # last stamp - first stamp
        "busy_seconds": busy_s,
        # Processing time / recording duration: the processed frames' busy time over the recording's length.
        "realtime_factor": busy_s / recording_s if recording_s > 0 else None,
        # The same for processing every frame at the processed frames' mean cost: over 1 / speed, frames must drop.
        "realtime_factor_every_frame": (busy_s / processed * player.released / recording_s
                                        if recording_s > 0 and processed else None),
        # The latest a frame was released after its stamp's time: the reader could not decode ahead fast enough.
        "max_release_lag_ms": round(player.max_release_lag_s * 1e3, 3),
    }


def latency_summary(latency_s: np.ndarray) -> dict:
    """p50 / p95 / p99 / max of per-frame latencies, in milliseconds (None without any)."""
    if len(latency_s) == 0:
        return dict.fromkeys(("p50_ms", "p95_ms", "p99_ms", "max_ms"))
    p50, p95, p99 = (float(v) for v in np.percentile(latency_s, [50, 95, 99]) * 1e3)
    return {"p50_ms": round(p50, 3), "p95_ms": round(p95, 3), "p99_ms": round(p99, 3),
            "max_ms": round(float(latency_s.max()) * 1e3, 3)}
