"""Background threads of the studio page: :class:`LatestWorker` runs UI jobs in order, newest per key."""

from __future__ import annotations

import threading
import time
import traceback
from typing import Any, Callable


class LatestWorker:
    """One background thread running submitted jobs in order; per key only the newest pending job runs."""

    def __init__(self, name: str = "studio-ui"):
        self._jobs: dict[str, Callable[[], Any]] = {}
        self._cv = threading.Condition()
        self._busy = False
        self._running: str | None = None   # the key of the job running now
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, key: str, fn: Callable[[], Any]) -> None:
        """Queue ``fn``; a job still pending under ``key`` is replaced."""
        with self._cv:
            self._jobs.pop(key, None)
            self._jobs[key] = fn
            self._cv.notify_all()

    def on_thread(self) -> bool:
        """True when called from the worker's own thread (inside a job)."""
        return threading.current_thread() is self._thread

    def pending_any(self) -> bool:
        """True while a job is queued or running."""
        with self._cv:
            return bool(self._jobs) or self._busy

    def pending(self, key: str) -> bool:
        with self._cv:
            return key in self._jobs

    def wait_idle(self, timeout: float = 10.0, prefix: str | None = None) -> bool:
        """Block until no job is pending or running (True), or ``timeout`` s passed (False). With ``prefix``:
        only jobs whose key starts with it count (one user of a worker shared by several)."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._has_work(prefix):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def _has_work(self, prefix: str | None) -> bool:
        if prefix is None:
            return bool(self._jobs) or self._busy
        running = self._busy and self._running is not None and self._running.startswith(prefix)
        return running or any(k.startswith(prefix) for k in self._jobs)

    def drop(self, prefix: str) -> None:
        """Forget the pending jobs whose key starts with ``prefix`` (a running one finishes)."""
        with self._cv:
            for k in [k for k in self._jobs if k.startswith(prefix)]:
                del self._jobs[k]
            self._cv.notify_all()

    def stop(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stopped = True
            self._jobs.clear()
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._jobs and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                key = next(iter(self._jobs))
                fn = self._jobs.pop(key)
                self._busy, self._running = True, key
            try:
                fn()
            except Exception:  # a failing job must not kill the worker
                print(f"studio ui: job {key!r} failed:\n{traceback.format_exc()}")
            finally:
                with self._cv:
                    self._busy, self._running = False, None
                    self._cv.notify_all()
