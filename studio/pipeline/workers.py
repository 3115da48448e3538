"""The worker process: the second core for :func:`studio.pipeline.extract`.

The detectors are numpy/OpenCV code driven from Python: in threads they hold the GIL most of the time
(measured: two threads are no faster than one), so the second core is used by one worker process (one per
process, spawned once by :func:`start_workers`, ~1 s, then reused). It reads the frames from the bundle's
decoded-frame cache (memory-mapped files, nothing is copied) and takes the tag stage or part of the hands'
per-frame work (:mod:`studio.pipeline.scheduler`); results are the same as in one process.
"""

from __future__ import annotations

import os
import sys
import threading

_POOL = None
_POOL_READY = threading.Event()
_POOL_LOCK = threading.Lock()


def _worker_init() -> None:
    """In the worker process, first: ignore Ctrl-C. A terminal sends SIGINT to the whole process group;
    the parent stops the worker itself (:func:`stop_workers`), so the worker must not die on it with a
    traceback of its own. OpenCV runs on this process's thread only: the two processes already use both
    cores, and its own threads cost ~10 % more CPU in the tag stage for nothing (measured)."""
    import signal

    import cv2

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    cv2.setNumThreads(1)


def _warm_worker() -> int:
    """Run in the worker once: import what the stages need (the first real task then starts at once)."""
    import studio.perception.hands  # noqa: F401
    import studio.perception.tongs  # noqa: F401
    from studio.perception.tags import TagDetector

    TagDetector("apriltag", nthreads=1)     # the library's tag-family tables (~0.1 s), made once
    TagDetector("apriltag", nthreads=1, quad_decimate=2.0)
    return os.getpid()


def start_workers(wait: bool = False, timeout: float = 60.0) -> bool:
    """Start the worker process (once per process; a spawned interpreter that imports the stages, ~1 s)
    for :func:`extract` to use from then on; ``wait``: until it is ready. Returns whether it is ready.
    ``STUDIO_WORKERS=0`` turns it off."""
    global _POOL
    if os.environ.get("STUDIO_WORKERS", "1").strip().lower() in ("0", "off", "no", "false"):
        return False
    with _POOL_LOCK:
        if _POOL is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_worker_init)
            if hasattr(threading, "_register_atexit"):    # shut down before concurrent.futures' own exit hook
                threading._register_atexit(stop_workers)
            # the worker is spawned by this first submit; it must not run the caller's main script again
            # (a script, pytest, the studio CLI): hide it while the process starts
            main = sys.modules.get("__main__")
            saved = {k: main.__dict__.pop(k) for k in ("__file__", "__spec__") if main is not None and k in main.__dict__}
            if main is not None:
                main.__spec__ = None
            try:
                fut = _POOL.submit(_warm_worker)
            finally:
                if main is not None:
                    main.__dict__.pop("__spec__", None)
                    main.__dict__.update(saved)
            fut.add_done_callback(lambda f: _POOL_READY.set() if not f.exception() else None)
    if wait:
        _POOL_READY.wait(timeout)
    return _POOL_READY.is_set()


def stop_workers() -> None:
    """Stop the worker process (also done at interpreter exit by concurrent.futures)."""
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
        _POOL_READY.clear()
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)


def worker_pids() -> list[int]:
    """Process ids of the worker process(es) (empty when none was started)."""
    pool = _POOL
    procs = getattr(pool, "_processes", None) or {}
    return [int(p) for p in list(procs)]


def worker_pool():
    """The worker process's executor when it is ready (:func:`start_workers`), else None (also once it
    broke: a killed worker; extractions then run in this process)."""
    pool = _POOL
    return pool if _POOL_READY.is_set() and pool is not None and not getattr(pool, "_broken", False) else None
