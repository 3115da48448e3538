"""The stage cache: results of the pipeline's pure stages by a key of exactly their inputs.

Keys are :func:`studio.hashing.cache_key` digests (20 hex characters here, as in every stage cache written
so far, so caches on disk stay valid); a bundle enters a key through :func:`bundle_fingerprint` (its meta
and the first and last frame files' stats, not its pixels). Results live in memory (the newest
``max_items``) and, with a folder, as pickles written atomically (a reader never sees half a file; a
corrupt one is recomputed).
"""

from __future__ import annotations

import pickle
import threading
from pathlib import Path
from typing import Any, Callable

from studio.hashing import cache_key
from studio.io.atomic import write_atomic
from studio.io.bundle import Bundle


KEY_LENGTH = 20     # hex characters of a stage key


def _key(*parts: Any) -> str:
    """A stage's cache key: :func:`studio.hashing.cache_key` of ``parts``."""
    return cache_key(*parts, length=KEY_LENGTH)


def bundle_fingerprint(bundle: Bundle) -> dict:
    """What identifies a bundle's content cheaply: its meta, frame count and first/last file stats."""
    files = (bundle._color_files or []) + (bundle._depth_files or [])
    stats = [(p.name, p.stat().st_size, int(p.stat().st_mtime)) for p in (files[:1] + files[-1:])] if files else []
    return {"path": str(bundle.root.resolve()), "meta": bundle.meta.to_json(), "n": len(bundle), "files": stats}


class StageCache:
    """Results of pipeline stages by key: in memory, and pickled under ``folder`` when given."""

    def __init__(self, folder: str | Path | None = None, max_items: int = 64):
        self.folder = Path(folder) if folder else None
        self.mem: dict[str, Any] = {}
        self.max_items = max_items
        self.hits: list[str] = []
        self.misses: list[str] = []
        self._lock = threading.Lock()     # stages may run in two threads

    def _lookup(self, stage: str, k: str) -> tuple[bool, Any]:
        with self._lock:
            if k in self.mem:
                self.hits.append(stage)
                return True, self.mem[k]
        if self.folder is not None and (self.folder / f"{k}.pkl").exists():
            try:
                value = pickle.loads((self.folder / f"{k}.pkl").read_bytes())
            except Exception:   # a corrupt cache file is recomputed, never fatal
                return False, None
            with self._lock:
                self.mem[k] = value
                self.hits.append(stage)
            return True, value
        return False, None

    def has(self, stage: str, key: str) -> bool:
        """Whether ``stage`` has a result for ``key`` (memory or disk), without counting a hit or a miss."""
        k = f"{stage}-{key}"
        with self._lock:
            if k in self.mem:
                return True
        return self.folder is not None and (self.folder / f"{k}.pkl").exists()

    def put(self, stage: str, key: str, value: Any) -> None:
        """Store ``value`` as the result of ``stage`` for ``key`` (memory, and disk with a folder)."""
        k = f"{stage}-{key}"
        with self._lock:
            self.mem[k] = value
            while len(self.mem) > self.max_items:
                self.mem.pop(next(iter(self.mem)))
        if self.folder is not None:
            write_atomic(self.folder / f"{k}.pkl", pickle.dumps(value), fsync=False)   # a cache: no fsync

    def get_or_run(self, stage: str, key: str, fn: Callable[[], Any]) -> Any:
        k = f"{stage}-{key}"
        found, value = self._lookup(stage, k)
        if found:
            return value
        with self._lock:
            self.misses.append(stage)
        value = fn()
        self.put(stage, key, value)
        return value
