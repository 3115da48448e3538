"""Atomic file writes: a file is either its old content or its new one, never a mix or a truncation.

The content goes to a temporary file in the same folder (so the rename stays on one file system), which is
flushed, optionally fsync'ed, then renamed over the target with ``os.replace``; on any failure the
temporary file is removed and the target is untouched. The new file gets the mode a plain ``open()`` would
give (0666 through the process umask, so 0644 under the usual umask 022): ``mkstemp`` alone gives 0600,
which other users of a shared robot machine cannot read.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Iterator


def process_umask() -> int:
    """The process umask, read from ``/proc/self/status`` (Linux) without changing it; else by setting and
    restoring it (not thread-safe, hence only the fallback)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    m = os.umask(0o022)
    os.umask(m)
    return m


def file_mode() -> int:
    """The mode a new regular file gets from ``open()``: 0666 without the umask's bits."""
    return 0o666 & ~process_umask()


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (a library writing the file
    itself); on success it gets :func:`file_mode` and replaces ``path``; on failure it is removed.
    ``suffix``: the temporary file's ending (a writer may choose the format by it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_file(path: str | os.PathLike, fsync: bool = True) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into; renamed over ``path`` when the block ends
    without an error (the folder is created). ``fsync``: make the content and the rename durable."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), file_mode())
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if fsync:
        _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (ignored where directories cannot be opened)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def write_atomic(path: str | os.PathLike, data: bytes | str, fsync: bool = True) -> Path:
    """Write ``data`` (text is UTF-8) to ``path`` atomically; returns the path."""
    with atomic_file(path, fsync=fsync) as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, obj: Any, indent: int | None = 2, fsync: bool = True) -> Path:
    """Write ``obj`` as JSON to ``path`` atomically; ``obj`` is serialised first, so an object that
    cannot be written never touches the disk."""
    return write_atomic(path, json.dumps(obj, indent=indent), fsync=fsync)
