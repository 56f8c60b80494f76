"""Writing results: JSON written atomically, and the provenance every result file carries."""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import platform
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from reloc_io import atomic_output


def write_json(path: str | Path, data: dict) -> None:
    """``data`` as indented JSON (numpy values and paths converted), written to a temporary name and renamed."""
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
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
