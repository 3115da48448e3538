"""The extraction pipeline: cached stages from a bundle, settings and the user's edits to a result.

Stages (each a pure function of its inputs; its cache key is a hash of exactly those inputs)::

    hands(bundle, hand settings)                         -> hand detections
    tags(bundle, tag settings)                           -> AprilTags per frame (tongs bundles)
    objects(bundle, object settings, hand boxes, tags, object box keyframes) -> object detections
    contact(hand boxes + overrides, object boxes, contact settings)           -> contact windows
    trajectory(hands, windows, trajectory settings)       -> grasp-point trajectory (world, m)

User edits (``annotations``: ``contact_windows``, ``box_overrides``) are inputs, never written into
detector output: a hand box override replaces that frame's box; object box overrides are keyframes for
the object tracker; user contact windows replace the detected ones (which are still reported).

Speed (640x480, 2 cores): frames come from the bundle's decoded-frame cache (:func:`preload`, one PNG decode
per frame for the life of the bundle's files; ingest fills it: ``studio synth``, ``studio import``, an
upload). The detectors are numpy/OpenCV driven from Python and hold the GIL most of the time: in threads
they are no faster than one after another (measured), so the second core is used by one worker process
(:func:`start_workers`, started by the server and the bench; ~1 s to spawn, then reused). When it is ready
and the bundle's decoded-frame cache is open, it maps the same cache files and runs the tag stage (tongs:
this process does the hands meanwhile; the worker streams each frame's tags as it finds them, five frames
to a file in a fresh folder under /dev/shm, the object detector here reads them as they come, and the
tags' final poses are made by whichever process claims a chunk first: the worker from the last chunk
backwards once it has found them all, this process from the first forwards once its own work is done; a
worker that fails or dies leaves the stage to this process, with the same result), or else a share of the hands' per-frame
work from the last frames backwards while this process works forwards and runs the object tracker beside
it, on hand boxes detected as the tracker reads them (:func:`studio.perception.hands.hand_stream`);
results are identical to one process (tested). Without it the tag stage runs in a thread beside the hands. The steps after the detectors (table plane, the hand's
depth and 3D point, hand-object gaps) are cached by their inputs too, so an edit re-runs only contact and
trajectory. ``timing`` reports wall seconds per stage (``hands_cpu_s`` / ``tags_cpu_s``: CPU seconds of
the thread that ran the stage, without its helper threads or the worker), ``cpu_s`` (this process's CPU
seconds, all threads), ``worker`` (1 when the worker process took part) and ``fps`` = frames / wall
seconds of the whole :func:`extract` call.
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
