"""How a Rerun recording of a localization run lives: its stream, its sinks, its file from creation to rename.

The pipeline builds a ``FrameLog`` per frame and hands it to a recorder from ``make_recorder``. With recording
off that recorder is a ``NullRecorder`` whose methods do nothing, so the pipeline never branches on "is
recording on". What a frame shows is ``reloc.visualization.recording_content``'s business; this module only
decides where the stream goes and guards its file:

- sinks: an ``.rrd`` file, a running viewer (``connect``), an in-process gRPC server and web viewer
  (``serve``), in any combination, on a dedicated ``rr.RecordingStream`` (never the global one);
- the file is written under a temporary name beside the final one and renamed into place by ``close()``;
  ``abort()``, an exception inside ``with recorder:``, or a recorder dropped unclosed removes it instead;
- rerun's file writer runs in its own thread and, on a full disk, truncates the file or blocks for ever: the
  recorder checks the space left before every frame and stops while there is still room for rerun to finish,
  and ``close()`` waits for the writer at most ``RecordingConfig.flush_timeout_s``;
- SIGINT, SIGTERM and SIGHUP are held while the stream is built.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import sys
import time
import urllib.parse
import uuid
import weakref
from pathlib import Path
from typing import Any

import rerun as rr

from reloc.errors import RecordingWedgedError
from reloc.visualization.recording_content import FrameLog, RecordingConfig, RecordingContent, RecordingError
from reloc_io import OutputError, atomic_output, room_left

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"


class NullRecorder:
    """Same methods as ``Recorder``; does nothing, writes nothing."""

    enabled = False
    rrd_path: Path | None = None
    serve_url: str | None = None

    def log_scene(self, **_: Any) -> None:
        pass

    def log_frame(self, frame: FrameLog) -> None:
        pass

    def close(self) -> None:
        pass

    def abort(self) -> None:
        pass

    def wait_while_serving(self) -> None:
        pass

    def __enter__(self) -> NullRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class Recorder:
    """Logs a localization run to a dedicated Rerun recording stream (file and/or viewer sinks).

    Build it with ``make_recorder``. Use it as a context manager, or call ``close()`` (on success: the
    ``.rrd`` appears under its final name) or ``abort()`` (on failure: nothing is left on disk).
    """

    enabled = True

    def __init__(self, rec: rr.RecordingStream, *, rrd_path: Path | None,
                 tmp_stack: contextlib.ExitStack | None, serve_url: str | None, config: RecordingConfig,
                 tmp_path: Path | None = None, label: str | None = None, live: bool = False):
        self._rec = rec
        self.rrd_path = rrd_path
        self._tmp_path = tmp_path  # the file rerun writes (renamed to rrd_path by close())
        self._label = label or (str(rrd_path) if rrd_path is not None else "")
        self._last_size = 0
        self._max_growth = 0
        self.serve_url = serve_url
        self.config = config
        self._stack = tmp_stack
        self._closed = False
        # Without a live viewer the plots are sent as columns at close().
        self._content = RecordingContent(rec, config, batch_scalars=not live)

    def log_scene(self, **scene: Any) -> None:
        """Log the static scene once; the arguments are ``RecordingContent.log_scene``'s."""
        self._check_space()
        self._content.log_scene(**scene)

    def log_frame(self, f: FrameLog) -> None:
        """Log one frame on the ``frame`` and ``time`` timelines."""
        if self._closed:
            raise RecordingError(f"frame {f.index}: recorder already closed")
        self._check_space()
        self._content.log_frame(f)

    def _check_space(self) -> None:
        """Stop (the temporary file removed by abort) while the disk still has room for rerun to finish."""
        if self._tmp_path is None:
            return
        try:
            size = self._tmp_path.stat().st_size
            free = min(room_left(self._tmp_path))
        except OSError:
            return  # nothing to measure; a real failure shows at close()
        self._max_growth = max(self._max_growth, size - self._last_size)
        self._last_size = size
        need = max(self.config.min_free_mb * 1e6, 8 * self._max_growth)
        if free < need:
            self.abort()
            raise OutputError(f"{self._label}: cannot write: no space left on the device ({free / 1e6:.1f} MB "
                              f"left for the recording, {need / 1e6:.1f} MB needed to go on)")

    def close(self) -> None:
        """Flush everything; the ``.rrd`` (if any) appears under its final name."""
        if self._closed:
            return
        self._content.finish()
        self._check_space()
        self._closed = True
        try:
            self._rec.flush(timeout_sec=self.config.flush_timeout_s)
        except RuntimeError as exc:
            lost = exc
        else:
            lost = None
        if lost is not None and self._tmp_path is not None and "timed out" in str(lost):
            # The file writer is stuck on a failed write: disconnect() would wait for it for ever.
            if self._stack is not None:
                err = RecordingWedgedError("wedged")
                self._stack.__exit__(type(err), err, None)  # removes the temporary file
            raise RecordingWedgedError(f"{self._label}: cannot write: the recording's writer stopped responding "
                                       f"for {self.config.flush_timeout_s:g} s (is the disk full?)") from lost
        if lost is not None and self._tmp_path is not None and "File-writer" in str(lost):
            self._rec.disconnect()
            if self._stack is not None:
                err = RecordingError("file writer failed")
                self._stack.__exit__(type(err), err, None)
            raise OutputError(f"{self._label}: cannot write: the recording's file writer failed (is the disk "
                              "full?)") from lost
        self._rec.disconnect()  # finalises the file sink (footer) and closes viewer connections
        if self._stack is not None:
            self._stack.close()  # atomic_output renames the temporary file into place
        if lost is not None:
            written = f"; {self.rrd_path} was written" if self.rrd_path is not None else ""
            raise RecordingError(f"streaming to the Rerun viewer failed: {lost}{written}") from lost

    def abort(self) -> None:
        """Stop recording and remove the unfinished file; nothing is left on disk."""
        if self._closed:
            return
        self._closed = True
        self._rec.disconnect()
        if self._stack is not None:
            err = RecordingError("recording aborted")
            self._stack.__exit__(type(err), err, None)  # atomic_output's failure path deletes the temp file

    def wait_while_serving(self) -> None:
        """With ``serve``, keep the process (and the in-process server) alive until Ctrl-C."""
        if self.serve_url is None:
            return
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(1.0)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@contextlib.contextmanager
def _signals_held():
    """Hold SIGINT, SIGTERM and SIGHUP for the duration of the block; one that came meanwhile is delivered (and
    its handler runs) right after it."""
    held = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _remove_if_left(path: Path) -> None:
    """Finaliser: a Recorder dropped without close()/abort() leaves no temporary file behind."""
    path.unlink(missing_ok=True)


def _check_viewer_listening(url: str) -> None:
    """Fail fast, with a clear message, when nothing listens at a --connect URL.

    Without this, rerun's gRPC client retries in the background: creating the recorder stalls for seconds
    and ``close()`` fails later with a generic error.
    """
    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise RecordingError(f"--connect {url}: expected a URL like {DEFAULT_CONNECT_URL}")
    port = parts.port or (9876 if parts.scheme == "rerun+http" else 443)
    try:
        socket.create_connection((parts.hostname, port), timeout=2.0).close()
    except OSError as exc:
        raise RecordingError(f"--connect {url}: no Rerun viewer is listening at {parts.hostname}:{port} "
                             f"({exc.strerror or exc}); start one with `rerun` first") from exc


def make_recorder(
    rrd_path: str | Path | None = None,
    *,
    connect: str | bool | None = None,
    serve: bool = False,
    serve_port: int = 9876,
    open_browser: bool = True,
    app_id: str = "cvae-reloc",
    recording_name: str | None = None,
    overwrite: bool = True,
    config: RecordingConfig | None = None,
    label: str | None = None,
) -> Recorder | NullRecorder:
    """A ``Recorder`` writing ``rrd_path`` and/or streaming to a viewer, or a ``NullRecorder`` if none asked.

    ``rrd_path``: written atomically (a temporary name beside it, renamed by ``close()``).
    ``connect``: a viewer URL (``True`` means ``DEFAULT_CONNECT_URL``), as ``rerun --connect``.
    ``serve``: host a gRPC server on ``serve_port`` in this process (``recorder.serve_url``), plus the web
    viewer opened in a browser when ``open_browser`` (as rerun's ``--serve``); call ``wait_while_serving()``
    before ``close()`` to keep it up. Several sinks may be combined.
    ``label``: how errors name the file (e.g. ``--rrd out.rrd`` when ``rrd_path`` is a run's temporary name).
    """
    if connect is True:
        connect = DEFAULT_CONNECT_URL
    if rrd_path is None and not connect and not serve:
        return NullRecorder()
    final_path = None if rrd_path is None else Path(rrd_path)
    if final_path is not None and final_path.suffix != ".rrd":
        raise RecordingError(f"{final_path}: a recording file must end in .rrd")
    if connect:
        _check_viewer_listening(str(connect))
    config = config or RecordingConfig()
    with _signals_held():  # a stream interrupted half-built fails in its __del__ at exit, on stderr
        rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
    if not rec.is_enabled():
        raise RecordingError("Rerun logging is disabled by the RERUN environment variable (RERUN=off); "
                             "unset it to write a recording")
    # Only our own timelines: log_tick/log_time would add two index columns to every row.
    rec.set_log_tick_enabled(False)
    rec.set_log_time_enabled(False)

    sinks: list = []
    serve_url = None
    if connect:
        sinks.append(rr.GrpcSink(str(connect)))
    if serve:
        try:
            server = rr.GrpcServerSink(port=int(serve_port))
        except Exception as exc:  # the bindings raise plain exceptions (e.g. port in use)
            raise RecordingError(f"--serve: cannot host a Rerun server on port {serve_port}: {exc}") from exc
        serve_url = server.uri
        sinks.append(server)
    stack: contextlib.ExitStack | None = None
    if final_path is not None:
        stack = contextlib.ExitStack()
        try:
            tmp = stack.enter_context(atomic_output(final_path, overwrite=overwrite))
        except FileExistsError as exc:
            raise RecordingError(str(exc)) from exc
        sinks.append(rr.FileSink(tmp))
    label = label or (str(final_path) if final_path is not None else None)
    try:
        try:
            rec.set_sinks(*sinks)  # the blueprint follows with log_scene or the first frame
        except RuntimeError as exc:  # the file sink writes its header at once (e.g. no space left)
            raise OutputError(f"{label}: cannot write: {exc}") from None
        rec.send_recording_name(recording_name or (final_path.stem if final_path else "localize"))
        if serve and open_browser:
            rr.serve_web_viewer(open_browser=True, connect_to=serve_url)
    except BaseException:
        if stack is not None:
            stack.__exit__(*sys.exc_info())
        raise
    recorder = Recorder(rec, rrd_path=final_path, tmp_stack=stack, serve_url=serve_url, config=config,
                        tmp_path=tmp if final_path is not None else None, label=label,
                        live=bool(connect or serve))
    if stack is not None:
        finaliser = weakref.finalize(recorder, _remove_if_left, tmp)
        stack.callback(finaliser.detach)
    return recorder


__all__ = ["DEFAULT_CONNECT_URL", "NullRecorder", "Recorder", "make_recorder"]
