"""The output policy and the settings mechanism of every command, at the bottom of the import graph: it imports no
other package of the project (the standard library, and pydantic for the settings), so every layer (``filter/``,
``sequences/``, ``reloc/``, the CLI, the benchmarks) may use it.

``reloc_io.atomic``: outputs checked before any work (nothing that exists is replaced unasked; an output is never
an input of its run), written under temporary names and renamed into place together. ``reloc_io.errors``:
``OutputError`` and ``OutputExistsError``. ``reloc_io.settings``: how a setting is declared (one pydantic field
with its type, range, choices and description), validated, loaded and reported.
"""

from .atomic import (
    OutputSet,
    atomic_output,
    check_output,
    describe_os_error,
    likely_write_failure,
    output_error,
    room_left,
)
from .errors import OutputError, OutputExistsError

__all__ = ["OutputSet", "atomic_output", "check_output", "describe_os_error", "likely_write_failure",
           "output_error", "room_left", "OutputError", "OutputExistsError"]
