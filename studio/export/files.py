"""Writing export files: atomically (a temporary file beside the target, then a rename), with the mode a
plain ``open()`` would give (0666 through the process umask, so 0644 under the usual umask 022; ``mkstemp``
alone gives 0600, which other users of a shared robot machine cannot read), and download names that are safe
on every file system."""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

from studio.export.formats import ExportError

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(name: str, fallback: str = "export") -> str:
    """``name`` with every run of characters other than letters, digits, ``.``, ``_`` and ``-`` replaced by
    ``_``, without leading dots or underscores (no hidden files, no ``..``), at most 120 characters; ``fallback`` when empty."""
    s = _UNSAFE.sub("_", str(name)).lstrip("._")[:120]
    return s or fallback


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


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` to write; on success it gets :func:`file_mode` and replaces ``path``;
    on failure it is removed. ``suffix``: the temporary file's ending (a writer may choose the format by it)."""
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


def _write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def _video_to(path: Path, make: Callable[[Path], Any]) -> Any:
    """Run ``make(raw_path)`` (the simulator writes an mp4 there), re-encode it for browsers
    (:func:`studio.export.video.to_browser_mp4`: H.264, yuv420p) and move it into place atomically."""
    from studio.export.video import to_browser_mp4

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, raw = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".raw.mp4", dir=path.parent)
    os.close(fd)
    try:
        out = make(Path(raw))
        if Path(raw).stat().st_size == 0:
            raise ExportError("the simulation wrote no video frames")
        with atomic_path(path, ".mp4") as tmp:
            to_browser_mp4(Path(raw), tmp)
        return out
    finally:
        with contextlib.suppress(OSError):
            os.unlink(raw)
