"""A small thread-safe least-recently-used map for memoising pure computations by a key of their inputs.

Used where a browser edit re-runs a step whose inputs did not change (grasp proposals, hinge fits, lid
tracking, robot loading): the caller builds the key from exactly those inputs and copies mutable values
in or out as it needs.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from typing import Any, Hashable

_MISSING = object()
_ALL: "weakref.WeakSet[Memo]" = weakref.WeakSet()


class Memo:
    """At most ``maxsize`` entries; the least recently used one goes first. Safe to share between threads."""

    def __init__(self, maxsize: int):
        self.maxsize = int(maxsize)
        self._d: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        _ALL.add(self)

    def clear(self) -> None:
        """Forget every entry."""
        with self._lock:
            self._d.clear()

    def get(self, key: Hashable, default: Any = None) -> Any:
        """The value stored under ``key`` (now the most recently used), else ``default``."""
        with self._lock:
            v = self._d.get(key, _MISSING)
            if v is _MISSING:
                return default
            self._d.move_to_end(key)
            return v

    def put(self, key: Hashable, value: Any) -> None:
        """Store ``value`` under ``key``, dropping the least recently used entries beyond ``maxsize``."""
        with self._lock:
            self._d[key] = value
            self._d.move_to_end(key)
            while len(self._d) > self.maxsize:
                self._d.popitem(last=False)

    def __len__(self) -> int:
        return len(self._d)


def clear_all() -> None:
    """Forget the entries of every :class:`Memo` of this process (a benchmark that must recompute)."""
    for m in list(_ALL):
        m.clear()
