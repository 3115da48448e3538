"""Running a dataset's jobs on Ray: in-process local Ray by default, a running cluster with ``address``.

The same code either way: one Ray task per demo that still needs work (:func:`studio.dataset.batch.run_job`,
``num_cpus=1``), so ``workers`` demos run at once locally (``ray.init(num_cpus=workers)``) and a cluster
runs as many as it has CPUs. A task writes its results to disk itself and returns only its row (a few
hundred bytes), so the driver's memory does not grow with the dataset; ``max_calls`` recycles a worker
process after that many demos, which bounds any growth inside a worker (MuJoCo, OMPL, detector state).
Demos whose inputs did not change since a finished job are answered from ``row.json`` in the driver
without a task. Workers find the ``studio`` package through ``PYTHONPATH`` (set in the job's runtime
environment to where this process imports it from; a remote cluster's nodes need it at the same path).
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from studio.dataset.batch import cached_row, error_row, job_key, run_job
from studio.dataset.folder import DatasetError, scan_dataset
from studio.dataset.summary import write_summary
from studio.errors import BundleError, StudioError

DEFAULT_MAX_CALLS = 25


@dataclass
class BatchResult:
    """What :func:`run_batch` did: the summary written, and this run's figures."""

    summary: dict
    run: dict


def _runtime_env() -> dict:
    import studio

    pkg_parent = str(Path(studio.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (pkg_parent, os.environ.get("PYTHONPATH", "")) if p)
    return {"env_vars": {"PYTHONPATH": path, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                         "STUDIO_WORKERS": "0", "OMP_NUM_THREADS": "1"}}


def start_ray(workers: int, address: str | None):
    """Connect to the cluster at ``address``, or start an in-process local Ray with ``workers`` CPUs;
    returns whether this call started Ray (then :func:`stop_ray` ends it)."""
    import ray

    if ray.is_initialized():
        return False
    kw = dict(runtime_env=_runtime_env(), logging_level=logging.WARNING, log_to_driver=False)
    try:
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, object_store_memory=80 * 2**20, **kw)
    except ConnectionError as e:
        raise StudioError(f"cannot connect to the Ray cluster at {address} ({e}); start it with 'ray start "
                          "--head' or leave out --address to run locally") from None
    return True


def stop_ray() -> None:
    import ray

    ray.shutdown()


def run_batch(dataset: str | Path, out: str | Path, workers: int = 1, address: str | None = None,
              settings: dict | None = None, on_row: Callable[[dict], None] | None = None,
              on_total: Callable[[int], None] | None = None, max_calls: int = DEFAULT_MAX_CALLS) -> BatchResult:
    """Extract, plan and simulate every demo of ``dataset``; write ``OUT/summary.json`` and its CSV.

    ``settings``: ``{"settings": partial studio Settings, "plan": PlanSettings fields}`` for every demo
    (a session's own annotations take precedence). ``on_total(n)`` once the number of demos is known,
    ``on_row(row)`` as each demo finishes (cached ones first). An empty dataset writes a summary with
    its warning and raises :class:`DatasetError`.
    """
    if workers < 1:
        raise StudioError(f"--workers {workers}: give at least 1")
    out = Path(out)
    settings = settings or {}
    t0 = time.perf_counter()
    try:
        ds = scan_dataset(dataset)
    except DatasetError as e:
        write_summary(out, [], [str(e)])
        raise
    if on_total:
        on_total(len(ds.demos))
    rows, todo = _triage(ds.demos, settings, out, on_row)
    t_jobs = time.perf_counter()
    if todo:
        rows += _run_on_ray(todo, settings, out, workers, address, on_row, max_calls)
    wall = time.perf_counter() - t0
    run = {"workers": workers, "address": address, "wall_s": round(wall, 3), "jobs": len(todo),
           "jobs_s": round(time.perf_counter() - t_jobs, 3),
           "demos_per_s": round(len(todo) / max(time.perf_counter() - t_jobs, 1e-9), 4) if todo else None}
    summary = write_summary(out, rows, ds.warnings, run)
    return BatchResult(summary, run)


def _triage(demos: list, settings: dict, out: Path, on_row: Callable[[dict], None] | None
            ) -> tuple[list[dict], list]:
    """(rows known without a job: broken demos and unchanged finished ones, [(demo, key) still to run])."""
    rows: list[dict] = []
    todo = []
    for demo in demos:
        try:
            key = job_key(demo, settings)
        except BundleError as e:
            rows.append(error_row(demo, "; ".join(e.problems)))
        except StudioError as e:
            rows.append(error_row(demo, str(e)))
        else:
            row = cached_row(demo, out, key)
            if row is None:
                todo.append((demo, key))
                continue
            row["run"] = {**row.get("run", {}), "cached": True}
            rows.append(row)
        if on_row:
            on_row(rows[-1])
    return rows, todo


def _run_on_ray(todo: list, settings: dict, out: Path, workers: int, address: str | None,
                on_row: Callable[[dict], None] | None, max_calls: int) -> list[dict]:
    import ray

    started = start_ray(workers, address)
    try:
        job = ray.remote(num_cpus=1, max_calls=max_calls, max_retries=1)(run_job)
        pending = {job.remote(d, settings, str(out.resolve()), key): d for d, key in todo}
        rows = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                demo = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as e:   # the worker died (out of memory, a crash in native code)
                    row = error_row(demo, f"its job died ({type(e).__name__}); run the batch again to retry it, "
                                          f"or 'studio simulate {demo.bundle_path}' to see the failure")
                rows.append(row)
                if on_row:
                    on_row(row)
        return rows
    finally:
        if started:
            stop_ray()
