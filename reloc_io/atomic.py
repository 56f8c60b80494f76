"""The output policy of every command: outputs are checked before any work, written under temporary names and
renamed into place together; nothing half-written survives, and nothing that exists is replaced unasked.

- ``check_output(path, flag=..., overwrite=..., inputs=...)`` refuses, before a run starts, an output that
  exists (unless ``overwrite``), that is one of the run's inputs or lies inside an input folder (whatever the
  flags), that has a directory in its way, or whose folder cannot be created or written to (probed by creating
  a file there, which is what the run will do).
- ``OutputSet`` holds the outputs of one run: ``tmp(flag)`` gives the temporary path to write, ``commit()``
  renames all of them into place after the last one is complete; an exception, SIGINT or SIGTERM (the CLI
  turns it into an exception) removes every temporary instead. An ``OSError`` while writing (no permission,
  no space, a file-size limit) becomes one ``OutputError`` naming the final path.
- ``atomic_output(path)`` is the one-file form for library code.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import resource
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from .errors import OutputError, OutputExistsError

# Flag names for messages when library code writes without one (e.g. a Python API call).
_NO_FLAG = ""
_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _where(path: Path, flag: str) -> str:
    return f"{flag} {path}" if flag else str(path)


def describe_os_error(exc: OSError) -> str:
    """The reason of a failed write in words (the errno's text, with the usual causes named)."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on the device"
    if exc.errno == errno.EFBIG:
        return "file too large (the file-size limit, ulimit -f, or the filesystem's)"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "read-only filesystem"
    if exc.errno == errno.EISDIR:
        return "a directory is in the way"
    return exc.strerror or str(exc)


def room_left(path: str | Path) -> tuple[float, float]:
    """Bytes that the file ``path`` can still grow by: (free space of its folder, what the file-size limit of
    ``ulimit -f`` leaves it; inf without a limit). OSError where the folder cannot be measured."""
    path = Path(path)
    st = os.statvfs(path.parent)
    limit, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    size = path.stat().st_size if path.exists() else 0
    return float(st.f_bavail * st.f_frsize), math.inf if limit == resource.RLIM_INFINITY else float(limit - size)


def likely_write_failure(path: str | Path) -> str:
    """Why a write into ``path``'s folder failed, for writers that report no errno (torch's zip writer): the
    disk, the file-size limit, or unknown."""
    try:
        free, under_limit = room_left(path)
    except OSError:
        return "the write failed"
    if free < 1 << 20:
        return "no space left on the device"
    if under_limit != math.inf:
        return "file too large (the file-size limit, ulimit -f, or the filesystem's)"
    return "the write failed"


def output_error(exc: OSError, path: str | Path, flag: str = _NO_FLAG) -> OutputError:
    return OutputError(f"{_where(Path(path), flag)}: cannot write: {describe_os_error(exc)}")


def _same_or_inside(out: Path, inp: Path) -> bool:
    """``out`` is the input file itself, or lies inside the input folder."""
    try:
        if out.exists() and inp.exists() and os.path.samefile(out, inp):
            return True
    except OSError:
        pass
    out_r, inp_r = out.resolve(), inp.resolve()
    return out_r == inp_r or (inp_r.is_dir() and inp_r in out_r.parents)


def check_output(path: str | Path, *, flag: str = _NO_FLAG, overwrite: bool = False,
                 inputs: Mapping[str, str | Path | None] | Iterable[str | Path] = (),
                 directory: bool = False) -> Path:
    """Refuse ``path`` as an output before any work (see the module doc); returns it as a Path.

    ``inputs``: the run's input paths (``{flag: path}`` or paths); a non-path input such as ``oracle`` or a
    ``synthetic:`` spec is ignored. ``directory``: the output is a folder (a folder-format sequence).
    """
    path = Path(path)
    where = _where(path, flag)
    items = inputs.items() if isinstance(inputs, Mapping) else ((_NO_FLAG, p) for p in inputs)
    for in_flag, inp in items:
        if isinstance(inp, str) and not Path(inp).exists():
            # a data spec: "synthetic:..." names no file; "path?option=value" names the path before "?"
            inp = None if inp.startswith("synthetic:") else inp.split("?", 1)[0]
        if inp is None or inp == "":
            continue
        if _same_or_inside(path, Path(inp)):
            what = f"{in_flag} {inp}" if in_flag else str(inp)
            raise OutputError(f"{where}: is an input of this run ({what}); choose another output")
    if path.is_dir() and not directory:
        raise OutputError(f"{where}: a directory is in the way")
    if path.exists() and not path.is_dir() and directory:
        raise OutputError(f"{where}: a file is in the way of the output folder")
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{where}: already exists (pass --overwrite to replace it)")
    # Nothing is created here: folders that do not exist yet are made when the output is written
    # (OutputSet.tmp), so a run refused later leaves none behind. The probe goes into the nearest folder that
    # exists, where those would be made.
    existing = next(p for p in [path.parent, *path.parent.parents] if p.exists())
    if not existing.is_dir():
        raise OutputError(f"{where}: {existing} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.probe-", dir=existing)
    except OSError as exc:
        raise OutputError(f"{where}: cannot write to {existing}: {describe_os_error(exc)}") from None
    os.close(fd)
    os.unlink(probe)
    return path


def _new_temp(path: Path, directory: bool) -> Path:
    prefix = f".{path.name}.tmp-"
    if directory:
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=path.parent))
        os.chmod(tmp, 0o777 & ~_umask())
    else:
        fd, name = tempfile.mkstemp(prefix=prefix, suffix=path.suffix, dir=path.parent)
        os.close(fd)
        tmp = Path(name)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the user's usual permissions
    return tmp


def _remove(tmp: Path) -> None:
    shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink(missing_ok=True)


def _move_into_place(tmp: Path, path: Path) -> None:
    if tmp.is_dir():
        if path.exists():
            # Move the old folder aside first so a failure never leaves neither.
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            path.rename(old)
            tmp.rename(path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(path)
    else:
        os.replace(tmp, path)


@contextlib.contextmanager
def atomic_output(path: str | Path, *, directory: bool = False, overwrite: bool = True,
                  flag: str = _NO_FLAG) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on error it is removed.

    ``directory=True`` yields a fresh temporary folder (for folder-format outputs).
    With ``overwrite=False`` an existing ``path`` raises OutputExistsError before anything is written.
    An OSError while writing becomes an OutputError naming ``path`` (and ``flag``).
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{_where(path, flag)}: already exists (pass --overwrite to replace it)")
    if path.is_dir() and not directory:
        raise OutputError(f"{_where(path, flag)}: a directory is in the way")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _new_temp(path, directory)
    except OSError as exc:
        raise output_error(exc, path, flag) from None
    try:
        yield tmp
        _move_into_place(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise output_error(exc, path, flag) from None
    except BaseException:
        _remove(tmp)
        raise


class OutputSet:
    """The outputs of one run, checked up front and renamed into place together by ``commit()``.

    ``outputs``: ``{flag: path or None}`` (None: not asked for). ``directories``: the flags whose output is a
    folder. ``labels``: how messages name an output (default: its flag), e.g. ``--out`` for the files of an
    output folder. Use as a context manager: leaving it by an exception (or a signal the CLI raised as one) removes
    every temporary; leaving it normally without ``commit()`` does too.
    """

    def __init__(self, outputs: Mapping[str, str | Path | None], *, overwrite: bool = False,
                 inputs: Mapping[str, str | Path | None] | Iterable[str | Path] = (),
                 directories: Iterable[str] = (), labels: Mapping[str, str] | None = None):
        self.overwrite = overwrite
        self.labels = {flag: (labels or {}).get(flag, flag) for flag in outputs}
        self.directories = set(directories)
        self.paths: dict[str, Path] = {}
        seen: dict[Path, str] = {}
        for flag, p in outputs.items():
            if p is None:
                continue
            p = Path(p)
            key = p.resolve()
            if key in seen:
                raise OutputError(f"{self.labels[flag]} {p}: the same file as {self.labels[seen[key]]}; each "
                                  "output needs its own path")
            seen[key] = flag
            self.paths[flag] = check_output(p, flag=self.labels[flag], overwrite=overwrite, inputs=inputs,
                                            directory=flag in self.directories)
        self._tmps: dict[str, Path] = {}
        self._made_dirs: list[Path] = []
        self.committed = False

    def __contains__(self, flag: str) -> bool:
        return flag in self.paths

    def final(self, flag: str) -> Path:
        return self.paths[flag]

    def tmp(self, flag: str) -> Path:
        """The temporary path to write the ``flag`` output to (made on first use, beside the final one)."""
        if flag not in self._tmps:
            path = self.paths[flag]
            try:
                missing = [p for p in [path.parent, *path.parent.parents] if not p.exists()]
                path.parent.mkdir(parents=True, exist_ok=True)
                self._made_dirs += missing  # deepest first: removed again, if empty, by discard()
                self._tmps[flag] = _new_temp(path, flag in self.directories)
            except OSError as exc:
                raise output_error(exc, path, self.labels[flag]) from None
        return self._tmps[flag]

    def flag_of(self, tmp: str | Path) -> str | None:
        for flag, t in self._tmps.items():
            if Path(tmp) == t:
                return flag
        return None

    def commit(self) -> None:
        """Rename every written temporary into place (all are complete by now)."""
        missing = [f for f in self.paths if f not in self._tmps]
        if missing:
            raise OutputError(f"{self.labels[missing[0]]} {self.paths[missing[0]]}: was never written")
        for flag, tmp in list(self._tmps.items()):
            try:
                _move_into_place(tmp, self.paths[flag])
            except OSError as exc:
                self.discard()
                raise output_error(exc, self.paths[flag], self.labels[flag]) from None
            del self._tmps[flag]
        self.committed = True

    def discard(self) -> None:
        for tmp in self._tmps.values():
            _remove(tmp)
        self._tmps.clear()
        if not self.committed:
            for d in self._made_dirs:
                with contextlib.suppress(OSError):
                    d.rmdir()  # only if empty
        self._made_dirs.clear()

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if isinstance(exc, OutputError):
            # raised by a writer that was handed our temporary path: name the output as the user gave it
            text = str(exc)
            for f, t in self._tmps.items():
                text = text.replace(str(t), f"{self.labels[f]} {self.paths[f]}")
            if text != str(exc):
                self.discard()
                raise type(exc)(text) from None
        flag = None
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            # A failed open names its file; a failed write (no space, a size limit) names none: it is the
            # output made last, the one being written.
            flag = self.flag_of(exc.filename) if exc.filename else None
            if flag is None and exc.errno in _WRITE_ERRNOS and self._tmps:
                flag = next(reversed(self._tmps))
        self.discard()  # after commit() there is nothing left to remove
        if flag is not None:
            raise output_error(exc, self.paths[flag], self.labels[flag]) from None
        return False
