"""The extraction pipeline: cached stages from a bundle, settings and the user's edits to a result.

Stages (each a pure function of its inputs; its cache key is a hash of exactly those inputs)::

    hands(bundle, hand settings)                         -> hand detections
    tags(bundle, tag settings)                           -> AprilTags per frame (tongs bundles, sized tags)
    objects(bundle, object settings, hand boxes, tags, object box keyframes) -> object detections
    contact(hand boxes + overrides, object boxes, contact settings)           -> contact windows
    trajectory(hands, windows, trajectory settings)       -> grasp-point trajectory (world, m)

User edits (``annotations``: ``contact_windows``, ``box_overrides``, read by
:func:`studio.annotations.box_override_frames`) are inputs, never written into detector output: a hand box
override replaces that frame's box; object box overrides are keyframes for the object tracker; user
contact windows replace the detected ones (which are still reported).

Modules, in the order data flows through them:

- :mod:`~studio.pipeline.stages`: :func:`preload` (every frame a memory read) and the steps after the
  detectors (hand depth and pose, table plane, proximity, hand-object gaps);
- :mod:`~studio.pipeline.tags`: whether the tag stage runs, and its result;
- :mod:`~studio.pipeline.workers`: the worker process on the second core;
- :mod:`~studio.pipeline.streams`: partial results streamed between the processes;
- :mod:`~studio.pipeline.scheduler`: the detector stages and the four ways they are scheduled;
- :mod:`~studio.pipeline.extract`: :func:`extract`, end to end;
- :mod:`~studio.pipeline.extraction`: the :class:`Extraction` result;
- :mod:`~studio.pipeline.cache` and :mod:`~studio.pipeline.timing`: the stage cache and the one timer.

``timing`` reports wall seconds per stage (``hands_cpu_s`` / ``tags_cpu_s``: CPU seconds of the thread that
ran the stage, without its helper threads or the worker), ``cpu_s`` (this process's CPU seconds, all
threads), ``worker`` (1 when the worker process took part) and ``fps`` = frames / wall seconds of the whole
:func:`extract` call. Measured speeds are in ``docs/`` (the benchmarks write them).
"""

from __future__ import annotations

from studio.pipeline.cache import StageCache, bundle_fingerprint
from studio.pipeline.extract import extract
from studio.pipeline.extraction import RESULT_VERSION, Extraction
from studio.pipeline.stages import hand_object_gaps, preload
from studio.pipeline.streams import _stream_root as _stream_root  # (the tests read these two)
from studio.pipeline.streams import _TagStream as _TagStream
from studio.pipeline.workers import start_workers, stop_workers, worker_pids, worker_pool

__all__ = ["RESULT_VERSION", "Extraction", "StageCache", "bundle_fingerprint", "extract", "hand_object_gaps",
           "preload", "start_workers", "stop_workers", "worker_pids", "worker_pool"]
