"""SIGTERM and SIGHUP end a command the way Ctrl-C does: as an exception, so that every ``with`` block that
holds a temporary output (``reloc_io.atomic``) removes it before the process exits. Python's default for
SIGTERM is to die at once, leaving temporaries behind."""

from __future__ import annotations

import signal
import threading


class Terminated(KeyboardInterrupt):
    """The process was asked to stop by a signal other than SIGINT."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_received: list[int] = []  # the signal that stopped this command, if any


def received() -> int | None:
    """The signal that stopped the command. A library that catches the exception raised in its code and
    raises another of its own (numba does, inside a compilation) still ends as an interrupt: the CLI asks."""
    return _received[-1] if _received else None


def _raise(signum, frame) -> None:
    # Once stopping, further signals would only interrupt the clean-up; ignore them (SIGKILL still works).
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    _received.append(signum)
    raise Terminated(signum)


def _raise_interrupt(signum, frame) -> None:
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    _received.append(signum)
    raise KeyboardInterrupt


SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def install() -> dict:
    """Route SIGTERM and SIGHUP to ``Terminated``, SIGINT to ``KeyboardInterrupt``; returns the handlers they
    replace, for ``restore``. Outside the main thread (where Python allows no handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _received.clear()
    previous = {sig: signal.getsignal(sig) for sig in SIGNALS}
    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGHUP, _raise)
    signal.signal(signal.SIGINT, _raise_interrupt)
    return previous


def restore(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def signum_of(exc: BaseException) -> int:
    if isinstance(exc, Terminated):
        return exc.signum
    return received() or signal.SIGINT


def exit_code(exc: BaseException) -> int:
    """128 + the signal number, as a shell reports a process that a signal ended: 130 for Ctrl-C, 143 for
    SIGTERM."""
    return 128 + signum_of(exc)


def name(exc: BaseException) -> str:
    return signal.Signals(signum_of(exc)).name
