"""Writing results: JSON written atomically, and the provenance every result file carries."""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
from array import array
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from reloc_io import atomic_output, output_error


def write_json(path: str | Path, data: dict) -> None:
    """``data`` as indented JSON (numpy values and paths converted), written to a temporary name and renamed.

    A top-level value that is a ``JsonRows`` is copied in from its file: the output is the same, byte for byte,
    as for the list it holds, and is written without holding that list in memory.
    """
    with atomic_output(path) as tmp:
        if not any(isinstance(v, JsonRows) for v in data.values()):
            tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")
            return
        with open(tmp, "wb") as f:  # what json.dumps(data, indent=2) writes, one top-level value at a time
            f.write(b"{\n")
            for k, (key, value) in enumerate(data.items()):
                f.write((b",\n" if k else b"") + f"  {json.dumps(str(key))}: ".encode())
                if isinstance(value, JsonRows):
                    value.copy_to(f)
                else:
                    f.write(json.dumps(value, indent=2, default=_json_default).replace("\n", "\n  ").encode())
            f.write(b"\n}\n")


class JsonRows:
    """A list of JSON values (a run's per-frame rows) kept on disk as they come, for ``write_json``.

    The values go to an unnamed temporary file in ``beside``'s folder (the output's own, so it is on the disk the
    output is written to; the system removes it when it is closed or the process ends), each already formatted
    as ``write_json`` writes it inside a top-level list; ``write_json`` then copies them. Memory: 8 B a value.
    ``beside``: the temporary path of the JSON they are written into, which a write error names.
    """

    def __init__(self, beside: str | Path):
        self.beside = Path(beside)
        try:
            self._file = tempfile.TemporaryFile(dir=self.beside.parent)
        except OSError as exc:
            raise output_error(exc, self.beside) from None
        self._ends = array("q")  # where each value ends in the file

    def append(self, value) -> None:
        text = ("    " + json.dumps(value, indent=2, default=_json_default).replace("\n", "\n    ")).encode()
        try:
            self._file.write(text if not self._ends else b",\n" + text)
        except OSError as exc:
            raise output_error(exc, self.beside) from None
        self._ends.append(self._ends[-1] + len(text) + 2 if self._ends else len(text))

    def __len__(self) -> int:
        return len(self._ends)

    def __iter__(self) -> Iterator:
        """The values again, read back from the file."""
        self._file.flush()
        start = 0
        for end in self._ends:
            self._file.seek(start)
            yield json.loads(self._file.read(end - start).lstrip(b",\n"))
            start = end
        self._file.seek(0, 2)

    def copy_to(self, f) -> None:
        """Write the list (``[...]``, indented as a top-level value's) to the binary file ``f``."""
        if not self._ends:
            f.write(b"[]")
            return
        try:
            self._file.flush()
        except OSError as exc:
            raise output_error(exc, self.beside) from None
        self._file.seek(0)
        f.write(b"[\n")
        shutil.copyfileobj(self._file, f, 1 << 20)
        f.write(b"\n  ]")
        self._file.seek(0, 2)

    def close(self) -> None:
        self._file.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, JsonRows):  # nested: read back (write_json streams top-level ones)
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


@functools.cache
def cpu_model() -> str:
    """``lscpu``'s model name (timings differ between machines; every result names its CPU)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return platform.processor() or "unknown"


@functools.cache
def commit() -> str | None:
    """The git commit of this source tree (with ``+dirty`` for uncommitted changes), or None outside git."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


_command: list[str] | None = None  # the command line, as the CLI received it (set_command)


def set_command(argv: list[str]) -> None:
    global _command
    _command = list(argv)


def provenance(checkpoint: str | Path | None = None) -> dict:
    """Where a result comes from: the command line, the commit, the CPU, the checkpoint and its hash, the time."""
    record = {"command": shlex.join(_command if _command is not None else sys.argv), "commit": commit(),
              "cpu": cpu_model(),
              "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    if checkpoint is not None and Path(checkpoint).is_file():
        record.update(checkpoint=str(checkpoint), checkpoint_sha256=sha256(checkpoint))
    elif checkpoint is not None:
        record["checkpoint"] = str(checkpoint)  # e.g. "oracle"
    return record
