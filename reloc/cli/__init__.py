"""The `reloc` command line: parses arguments and dispatches; turns known errors into one line.

One module per subcommand (``reloc/cli/NAME.py``), each with ``add_parser(subparsers)`` and ``run(args) -> int``;
they only parse arguments and call library functions. Shared argument groups live in ``reloc.cli.args``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from filter.errors import FilterError
from reloc.cli import signals
from reloc.errors import RecordingWedgedError, RelocError
from reloc.outputs import set_command
from reloc_io import OutputError
from sequences.errors import SequenceError

KNOWN_ERRORS = (SequenceError, OutputError, RelocError, FilterError)
DESCRIPTION = ("cvae-reloc: probabilistic visual relocalization among repetitive structure (a CVAE pose "
               "posterior and a particle filter). `reloc COMMAND --help` for each command.")
# Order is the order shown in `reloc --help`.
COMMANDS = ["scene", "info", "train", "calibrate", "evaluate", "sample", "localize", "kidnap", "demo", "export",
            "config"]


class ArgumentParser(argparse.ArgumentParser):
    """argparse reporting a bad command line like every other error of the CLI: one line on stderr,
    ``reloc CMD: error: FLAG: what was expected, got what``, and exit status 2 (no usage block; ``--help`` has
    it). Subcommand parsers are of this class too (argparse builds them with the parent's class)."""

    def error(self, message: str):
        message = " ".join(message.removeprefix("argument ").split())
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="reloc", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"reloc.cli.{name}")
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line parsed; an argument no command takes is reported by that command's parser."""
    args, extra = build_parser().parse_known_args(argv)
    if extra:
        args._parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run one command. Known errors are one line and exit 2; SIGINT, SIGTERM and SIGHUP stop it like Ctrl-C
    (every temporary output removed) with exit 128 + the signal's number."""
    # rerun's Rust core logs its own failures (e.g. a file sink on a full disk) to stderr; the recorder turns
    # them into the command's one error line. RUST_LOG set by the user wins.
    os.environ.setdefault("RUST_LOG", "off")
    previous = signals.install()
    try:
        return _main(argv)
    finally:
        signals.restore(previous)


def _one_line_warnings(command: str):
    """A recorder's fault the readers handle (a bag cut short, a damaged chunk) is one ``warning:`` line on stderr,
    as errors are; other warnings keep Python's format."""
    import warnings

    from sequences.mcap_bag import DamagedBagWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, DamagedBagWarning):
            print(f"reloc {command}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    return shown


def _main(argv: list[str] | None) -> int:
    import warnings

    try:
        args = parse_args(argv)
    except KeyboardInterrupt as exc:
        print(f"reloc: interrupted by {signals.name(exc)}", file=sys.stderr)
        return signals.exit_code(exc)
    set_command(["reloc", *(sys.argv[1:] if argv is None else argv)])
    previous_show = _one_line_warnings(args.command)
    try:
        return _run(args)
    finally:
        warnings.showwarning = previous_show


def _run(args) -> int:
    try:
        if getattr(args, "engine", None) is not None:  # a process-wide setting, as torch's thread count
            from reloc.inference.engines import set_default_engine

            set_default_engine(args.engine)
        return int(args._run(args) or 0)
    except KNOWN_ERRORS as exc:
        if signals.received() is not None:  # an error that a signal caused (see signals.received)
            return _interrupted(args, exc)
        print(f"reloc {args.command}: error: {exc}", file=sys.stderr)
        if isinstance(exc, RecordingWedgedError):
            # rerun's writer thread is blocked for good: leaving normally would wait for it at exit, for ever.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(2)
        return 2
    except KeyboardInterrupt as exc:
        return _interrupted(args, exc)
    except Exception as exc:
        if signals.received() is None:
            raise
        return _interrupted(args, exc)


def _interrupted(args, exc: BaseException) -> int:
    kept = getattr(exc, "kept", None)  # e.g. train: the last complete checkpoint, which --resume continues
    print(f"reloc {args.command}: interrupted by {signals.name(exc)}; "
          f"{kept or 'unfinished outputs removed, nothing written'}", file=sys.stderr)
    return signals.exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
