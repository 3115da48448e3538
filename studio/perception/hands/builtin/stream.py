"""Running the built-in detector over frames, optionally sharing its per-frame work with a worker process,
and smoothing its grasp points."""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Sequence

import numpy as np

from studio.perception.hands.builtin.detector import _Builtin, _Prepared
from studio.perception.hands.detection import HandDetection

def _smooth_points(dets: list[HandDetection | None], frames: Sequence[int], k: int) -> None:
    """Average grasp points over ``k`` consecutive frames (centred window, gaps break it)."""
    if k <= 1:
        return
    r = k // 2
    pts = [d.grasp_point_camera if d is not None else None for d in dets]
    for j, d in enumerate(dets):
        if d is None or pts[j] is None:
            continue
        acc = []
        for q in range(max(0, j - r), min(len(dets), j + r + 1)):
            if pts[q] is not None and abs(frames[q] - frames[j]) <= r:
                acc.append(pts[q])
        d.grasp_point_camera = np.mean(acc, axis=0)


# ------------------------------------------------------------------------------------------------
# MediaPipe adapter


_CHUNK = 6      # frames per piece of work handed to a worker process


def _run_builtin(det: _Builtin, frames: list[int], on_frame, workers=None) -> list[HandDetection | None]:
    """The built-in detector over ``frames`` (:func:`_iter_builtin` to the end)."""
    return list(_iter_builtin(det, frames, on_frame, workers))


def _iter_builtin(det: _Builtin, frames: list[int], on_frame, workers=None):
    """The built-in detector over ``frames``, one detection per frame as it is final (a generator). With
    ``workers`` (a one-process executor of :func:`studio.pipeline.worker_pool`, reading the bundle's
    decoded-frame cache), :meth:`_Builtin.prepare` of the frames is shared: this process takes chunks from
    the start, the worker from the end (a chunk it has not started is taken back), and
    :meth:`_Builtin.finish` consumes them in frame order. Whatever the worker cannot do (no frame cache, a
    failure) is done here; the result equals the sequential run. Closing the generator early cancels
    what the worker has not started and waits for what it has."""
    chunks = [frames[a:a + _CHUNK] for a in range(0, len(frames), _CHUNK)]
    futs: dict[int, Any] = {}
    if workers is not None and det.model is not None and len(chunks) >= 4:
        from studio.io.bundle import bundle_spec

        spec = bundle_spec(det.b)
        if spec is not None:
            key = f"{os.getpid()}-{id(det)}-{time.time_ns()}"
            try:
                workers.submit(_worker_init, key, spec, det.worker_state())
                # looked up on the package: the one name callers (and tests) replace it by
                prepare = getattr(sys.modules["studio.perception.hands"], "_worker_prepare", _worker_prepare)
                for c in range(len(chunks) - 1, 0, -1):      # the worker works backwards from the end
                    futs[c] = workers.submit(prepare, key, chunks[c], det.table)
            except Exception:   # noqa: BLE001 - a broken or shut-down pool: everything here
                futs = {}
    try:
        for c, chunk in enumerate(chunks):
            got = None
            fut = futs.pop(c, None)
            if fut is not None and not fut.cancel():      # started by the worker: wait for it
                try:
                    got = fut.result()
                except Exception:   # noqa: BLE001 - the worker failed: redo it here
                    got = None
            for j, f in enumerate(chunk):
                p = got[j] if got is not None else (det.prepare(f) if det.model is not None else None)
                out = det.finish(f, p) if p is not None else None
                if on_frame is not None:
                    on_frame()
                yield out
    finally:
        for fut in futs.values():
            fut.cancel()
        for fut in futs.values():       # none may still be running when the caller goes on
            if not fut.cancelled():
                try:
                    fut.result()
                except Exception:   # noqa: BLE001
                    pass




_WORKER: dict[str, _Builtin] = {}


def _worker_init(key: str, spec, state: dict) -> bool:
    """In a worker process: the detector of ``key`` (state from :meth:`_Builtin.worker_state`) on the
    bundle of ``spec`` read from its decoded-frame cache; False (and nothing kept) when that cache is gone."""
    from studio.io.bundle import bundle_from_spec

    _WORKER.clear()
    b = bundle_from_spec(spec)
    if b is None:
        return False
    det = _Builtin(b, state["st"], state["frames"])
    det.load_state(state)
    _WORKER[key] = det
    return True


def _worker_prepare(key: str, frames: list[int], table) -> list["_Prepared"] | None:
    """In a worker process: :meth:`_Builtin.prepare` of ``frames`` with ``table``, without the images."""
    det = _WORKER.get(key)
    if det is None:
        return None
    return [det.prepare(f, table).slim() for f in frames]

