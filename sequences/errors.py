"""Exceptions raised by the sequence readers and writers.

Library code raises these; the CLI turns them into one-line messages and exit code 2. An output that cannot be
written (it exists, it is an input, no space) raises ``reloc_io.errors.OutputError`` instead, from the output
policy that the writers share with every command.
"""

from __future__ import annotations

from pathlib import Path


class SequenceError(Exception):
    """Base class for every error the sequences layer raises on bad input."""


class FormatError(SequenceError):
    """A file exists but its content is not what the format expects.

    The message always names the file, and the line or field where that makes sense.
    """

    def __init__(self, path: str | Path, message: str, *, line: int | None = None, field: str | None = None):
        self.path = Path(path)
        self.line = line
        self.field = field
        where = str(self.path)
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f" [{field}]"
        super().__init__(f"{where}: {message}")


class MissingDataError(SequenceError):
    """A file, folder or topic the format needs is absent."""


class UnknownFormatError(SequenceError):
    """No reader recognises the path."""
