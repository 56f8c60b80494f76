"""Exceptions of the output policy (``reloc_io.atomic``).

``OutputError`` is their base: a library raises it where an output cannot be written, and the CLI turns it into
one line and exit code 2, as it does the errors of the other packages.
"""

from __future__ import annotations


class OutputError(Exception):
    """An output cannot be written: it is an input, a directory is in the way, no permission, no space."""


class OutputExistsError(OutputError, FileExistsError):
    """An output path already exists and overwriting was not asked for."""
