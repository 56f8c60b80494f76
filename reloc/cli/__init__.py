"""The `reloc` command line: parses arguments and dispatches; turns known errors into one line.

One module per subcommand (``reloc/cli/NAME.py``), each with ``add_parser(subparsers)`` and ``run(args) -> int``;
they only parse arguments and call library functions. Shared argument groups live in ``reloc.cli.args``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from filter.errors import FilterError
from reloc.errors import RelocError
from reloc.outputs import set_command
from sequences.errors import SequenceError

KNOWN_ERRORS = (SequenceError, RelocError, FilterError)
DESCRIPTION = ("cvae-reloc: probabilistic visual relocalization among repetitive structure (a CVAE pose "
               "posterior and a particle filter). `reloc COMMAND --help` for each command.")
# Order is the order shown in `reloc --help`.
COMMANDS = ["scene", "info", "train", "evaluate", "sample", "localize", "kidnap", "demo", "export"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="reloc", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"reloc.cli.{name}")
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    set_command(["reloc", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args._run(args) or 0)
    except KNOWN_ERRORS as exc:
        print(f"reloc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"reloc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
