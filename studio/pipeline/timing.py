"""The one timing helper of the pipeline: wall seconds (and optionally this thread's CPU seconds) of a block.

:func:`extract` reports ``timing``: ``<stage>_s`` wall seconds per stage and, for the detector stages,
``<stage>_cpu_s``, the CPU seconds of the thread that ran the stage (``time.thread_time``: without its
helper threads or the worker process). Every stage is timed through :func:`timed`, so the keys and their
rounding are the same everywhere.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterator

DIGITS = 4      # seconds are reported to 0.1 ms


@contextmanager
def timed(timing: dict[str, float], name: str, cpu: bool = False) -> Iterator[None]:
    """Record the block's wall seconds as ``timing[name + "_s"]`` (also when it raises) and, with ``cpu``,
    this thread's CPU seconds as ``timing[name + "_cpu_s"]``."""
    t0, c0 = time.perf_counter(), time.thread_time()
    try:
        yield
    finally:
        timing[f"{name}_s"] = round(time.perf_counter() - t0, DIGITS)
        if cpu:
            timing[f"{name}_cpu_s"] = round(time.thread_time() - c0, DIGITS)
