"""Writing export files: atomically with the mode a plain ``open()`` would give (:mod:`studio.io.atomic`,
0644 under the usual umask), and download names that are safe on every file system."""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable

from studio.exports.formats import ExportError
from studio.io.atomic import atomic_path, file_mode, process_umask

__all__ = ["atomic_path", "file_mode", "process_umask", "safe_name"]

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(name: str, fallback: str = "export") -> str:
    """``name`` with every run of characters other than letters, digits, ``.``, ``_`` and ``-`` replaced by
    ``_``, without leading dots or underscores (no hidden files, no ``..``), at most 120 characters; ``fallback`` when empty."""
    s = _UNSAFE.sub("_", str(name)).lstrip("._")[:120]
    return s or fallback


def _write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def _video_to(path: Path, make: Callable[[Path], Any]) -> Any:
    """Run ``make(raw_path)`` (the simulator writes an mp4 there), re-encode it for browsers
    (:func:`studio.exports.video.to_browser_mp4`: H.264, yuv420p) and move it into place atomically."""
    from studio.exports.video import to_browser_mp4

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
