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

import hashlib
import json
import os
import pickle
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from studio.io.bundle import Bundle
from studio.perception.contact import (CameraPlane, ContactInputs, DepthBlobHands, ObjectMask, contact_windows,
                                       contacts_3d, filter_by_proximity, proximity_track)
from studio.perception.geometry import robust_depth, table_plane
from studio.perception.hands import HandDetection, detect_hands, hand_stream
from studio.perception.hands.detect import NO_DEPTH_WARNING
from studio.perception.objects import detect_objects
from studio.perception.trajectory import build_trajectory
from studio.perception.trajectory import lift as lift_hands
from studio.settings import PerceptionSettings

RESULT_VERSION = 1


def _key(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:20]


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
            self.folder.mkdir(parents=True, exist_ok=True)
            tmp = self.folder / f".{k}.{threading.get_ident()}.tmp"
            tmp.write_bytes(pickle.dumps(value))
            tmp.replace(self.folder / f"{k}.pkl")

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


# -- the worker process -----------------------------------------------------------------------------
# The detectors are numpy/OpenCV code driven from Python: in threads they hold the GIL most of the time
# (measured: two threads are no faster than one), so the second core is used by one worker process. It
# reads the frames from the bundle's decoded-frame cache (memory-mapped files, nothing is copied) and
# takes the tag stage and part of the hands' per-frame work; results are the same as in one process.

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


class _HandsFailed(BaseException):
    """The hands stage failed while the object detector read a box (a BaseException: its per-frame
    ``except Exception`` must not swallow it); ``error`` is the original exception."""

    def __init__(self, error: BaseException):
        super().__init__(str(error))
        self.error = error


class _LazyBoxes:
    """The hand boxes (as :func:`extract` reports them, overrides applied) of a
    :class:`studio.perception.hands.HandStream`: ``boxes[k]`` detects the hands up to frame ``k`` first."""

    lazy = True

    def __init__(self, stream, n: int, overrides: dict[int, Any]):
        self.stream, self.n, self.overrides = stream, n, overrides

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int):
        if not isinstance(k, int) or not 0 <= k < self.n:
            raise IndexError(k)
        try:
            det = self.stream.get(k)
        except Exception as e:  # noqa: BLE001 - re-raised by extract as it was
            raise _HandsFailed(e) from e
        box = self.overrides[k] if k in self.overrides else (None if det is None else det.box)
        return None if box is None else _box_list(np.asarray(box, float))

    def __iter__(self):
        return (self[k] for k in range(self.n))


_TAG_CHUNK = 5      # frames per streamed file of tags


def _chunk_path(folder: str, k0: int, kind: str) -> Path:
    return Path(folder) / f"{k0:06d}.{kind}"


def _claim(folder: str, k0: int) -> bool:
    """Take the posing of the chunk starting at frame ``k0`` (atomic across processes: the first caller wins)."""
    try:
        os.close(os.open(_chunk_path(folder, k0, "claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        return False


def _write_chunk(folder: str, k0: int, kind: str, chunk: list) -> None:
    """One chunk file, written whole and then renamed: a reader never sees a partial one. Fails once the
    reader has given up (its folder is gone), which stops the writer."""
    final = _chunk_path(folder, k0, kind)
    part = final.with_suffix(".part")
    part.write_bytes(pickle.dumps(chunk, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(part, final)


def _tags_in_worker(spec: tuple, st: PerceptionSettings, stream_dir: str | None = None
                    ) -> tuple[tuple | None, float, float] | None:
    """In the worker process: the tag detection (:func:`_tag_detections`) on the bundle of ``spec``, with its
    wall and CPU seconds there.

    With ``stream_dir`` the tags are streamed instead, as :class:`_TagStream` reads them: every
    ``_TAG_CHUNK`` frames one file ``{first frame:06d}.raw`` (a list of per-frame tag lists, without their
    final poses) as they are found; then, from the last chunk backwards, each chunk this process can claim
    (:func:`_claim`) is posed (:class:`studio.perception.tongs.TagPoser`) into ``{first frame:06d}.posed``,
    until it meets the chunks the caller claimed (posing them itself, from the first forwards). Whoever poses
    a chunk, its poses are the same. The result then carries only the warnings: ``((None, warnings), wall s,
    CPU s)``."""
    from studio.io.bundle import bundle_from_spec
    from studio.perception.tongs import TagPoser

    t0, c0 = time.perf_counter(), time.process_time()
    b = bundle_from_spec(spec)
    if b is None:
        return None
    if stream_dir is None:
        tags, warn = _tag_detections(b, st, None)
        return (tags, warn), time.perf_counter() - t0, time.process_time() - c0
    chunk: list = []
    n = len(b)

    def on_tags(k: int, dets: list) -> None:
        chunk.append(dets)
        if len(chunk) >= _TAG_CHUNK or k == n - 1:
            _write_chunk(stream_dir, k - len(chunk) + 1, "raw", chunk)
            chunk.clear()

    tags, warn = _tag_detections(b, st, None, on_tags=on_tags, poses=False)
    poser = TagPoser(b.meta, _tag_settings(st), b.has_depth)
    for k0 in reversed(range(0, n, _TAG_CHUNK)):
        if not _claim(stream_dir, k0):
            break                   # the caller has it, and every chunk before it
        part = tags[k0:k0 + _TAG_CHUNK]
        for j, dets in enumerate(part):
            poser(dets, b.depth_raw(k0 + j) if poser.refine else None)
        _write_chunk(stream_dir, k0, "posed", part)
    return (None, warn), time.perf_counter() - t0, time.process_time() - c0


class _TagsFailed(BaseException):
    """The worker's tag stream broke while the object detector read a frame's tags (a BaseException: the
    detector's per-frame ``except Exception`` must not swallow it)."""


def _stream_root() -> Path:
    """Where streamed partial results go: memory-backed /dev/shm when there is one."""
    import tempfile

    shm = Path("/dev/shm")
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())


class _TagStream:
    """The tags of one extraction as the worker streams them (:func:`_tags_in_worker`) into a fresh folder:
    ``tags[k]`` waits for frame ``k`` with its final poses and gives it as :func:`extract` reports tags
    (dicts); :meth:`detections` gives every frame's :class:`TagDetection` list once all are in. A chunk the
    worker has not claimed for posing is claimed and posed here with ``poser(tags, k)``: the two processes
    share the posing, meeting where they do. Raises :class:`_TagsFailed` when the worker fails or ends
    without a frame. :meth:`close` removes the folder."""

    lazy = True

    def __init__(self, n: int, poser: Callable[[list, int], None], on_frame: Callable | None = None):
        import tempfile

        self.dir = tempfile.mkdtemp(prefix="studio-tags-", dir=_stream_root())
        self.n, self.poser, self.on_frame, self.fut = n, poser, on_frame, None
        self.frames: dict[int, list] = {}
        self.dicts: dict[int, list[dict]] = {}
        self.mine: set[int] = set()         # chunks claimed by this process
        self.posed_here = 0                 # chunks posed here (the rest by the worker)

    def __len__(self) -> int:
        return self.n

    def _load(self, path: Path) -> list:
        try:
            return pickle.loads(path.read_bytes())
        except Exception as e:  # noqa: BLE001 - an unreadable file
            raise _TagsFailed(f"the worker's tags {path.name}: {e}") from e

    def _wait(self, k: int) -> list:
        k0 = k - k % _TAG_CHUNK
        while k not in self.frames:
            posed, raw = _chunk_path(self.dir, k0, "posed"), _chunk_path(self.dir, k0, "raw")
            if k0 not in self.mine and posed.exists():
                chunk = self._load(posed)
            elif k0 in self.mine or (raw.exists() and _claim(self.dir, k0)):
                self.mine.add(k0)
                if not raw.exists():
                    self._check_worker(k)
                    time.sleep(0.002)
                    continue
                chunk = self._load(raw)
                for j, dets in enumerate(chunk):
                    self.poser(dets, k0 + j)
                self.posed_here += 1
            else:
                self._check_worker(k)
                time.sleep(0.002)
                continue
            for j, dets in enumerate(chunk):
                self.frames[k0 + j] = dets
                if self.on_frame is not None:
                    self.on_frame()
        return self.frames[k]

    def _check_worker(self, k: int) -> None:
        """Raise :class:`_TagsFailed` when the worker's task has ended without frame ``k``'s chunk."""
        if not self.fut.done():
            return
        k0 = k - k % _TAG_CHUNK
        if _chunk_path(self.dir, k0, "posed").exists() or (
                k0 in self.mine and _chunk_path(self.dir, k0, "raw").exists()):
            return                  # written just before the task ended
        try:
            got = self.fut.result()
        except BaseException as e:  # noqa: BLE001 - the worker failed, died or was cancelled
            raise _TagsFailed(str(e)) from e
        if got is None:
            raise _TagsFailed("the worker could not open the bundle's frames")
        if (k0 not in self.mine and _chunk_path(self.dir, k0, "raw").exists()
                and not _chunk_path(self.dir, k0, "claim").exists()):
            return                  # unclaimed: the caller's next look claims and poses it
        raise _TagsFailed(f"the worker's tags of frame {k} are missing")

    def __getitem__(self, k: int) -> list[dict]:
        if not isinstance(k, int) or not 0 <= k < self.n:
            raise IndexError(k)
        if k not in self.dicts:
            self.dicts[k] = _tag_dicts(self._wait(k))
        return self.dicts[k]

    def __iter__(self):
        return (self[k] for k in range(self.n))

    def detections(self) -> tuple[list[list], list[str], tuple[float, float]]:
        """Every frame's tags, the detection's warnings, and the worker's (wall s, CPU s)."""
        frames = [self._wait(k) for k in range(self.n)]
        try:
            got = self.fut.result()
        except BaseException as e:  # noqa: BLE001
            raise _TagsFailed(str(e)) from e
        return frames, list(got[0][1]), (got[1], got[2])

    def close(self) -> None:
        import shutil

        shutil.rmtree(self.dir, ignore_errors=True)


def preload(bundle: Bundle, threads: int = 2, frame_cache: bool = True, wait: bool = True) -> None:
    """Make every frame a memory read for the stages: open the bundle's decoded-frame cache (writing it
    first when missing: each frame is decoded once, in ``threads`` threads, cv2 drops the GIL; with
    ``wait`` False this goes on in the background while the stages read the frames already decoded);
    without it (``frame_cache`` False, ``STUDIO_FRAME_CACHE=off``, over budget or no disk) decode every
    frame into the bundle's in-memory frame cache."""
    if frame_cache and bundle.write_frame_cache(threads=threads, wait=wait):
        return
    n = len(bundle)
    bundle.cache_size = max(bundle.cache_size, n)
    if bundle._video is not None:       # a video decodes sequentially
        for k in range(n):
            bundle.color(k)
        threads = 1
    with ThreadPoolExecutor(max_workers=threads) as ex:
        list(ex.map(lambda k: (bundle.color(k) if bundle._video is None else None, bundle.depth_raw(k)), range(n)))


@dataclass
class Extraction:
    """The result of :func:`extract`; ``to_json()`` is what ``studio extract`` writes."""

    n_frames: int
    fps: float
    hand: list[HandDetection | None]
    hand_boxes: list[list[float] | None]
    object_boxes: list[list[float] | None]
    object_sources: list[str | None]
    tags: list[list[dict]] | None
    contact_windows: list[list[int]]
    detected_contact_windows: list[list[int]]
    signals: dict
    trajectory_world: np.ndarray
    phase: list[str]
    table_height: float | None
    warnings: list[str]
    timing: dict = field(default_factory=dict)
    tongs: dict | None = None
    handpose: Any = None        # studio.perception.handpose.stage.HandPoses when the hands have keypoints

    def to_json(self) -> dict:
        traj_frames = [k for k in range(self.n_frames) if np.all(np.isfinite(self.trajectory_world[k]))]
        return {
            "version": RESULT_VERSION,
            "frames": self.n_frames,
            "fps": self.fps,
            "contact_windows": self.contact_windows,
            "detected_contact_windows": self.detected_contact_windows,
            "trajectory": {"frames": traj_frames,
                           "world": [np.round(self.trajectory_world[k], 5).tolist() for k in traj_frames],
                           "phase": [self.phase[k] for k in traj_frames]},
            "hand_boxes": self.hand_boxes,
            "hand_detectors": [None if h is None else (getattr(h, "detector", None) or "user") for h in self.hand],
            "object_boxes": self.object_boxes,
            "object_sources": self.object_sources,
            "tags": self.tags,
            "tongs": self.tongs,
            "handpose": None if self.handpose is None else self.handpose.to_json(),
            "signals": self.signals,
            "table_height": self.table_height,
            "warnings": self.warnings,
            "timing": self.timing,
        }


def _box_list(b) -> list[float] | None:
    return None if b is None else [round(float(x), 2) for x in b]


def _wants_tags(bundle: Bundle, st: PerceptionSettings) -> bool:
    if st.tags is not None:
        return st.tags
    return bundle.meta.tag_size is not None or st.tag_size is not None or bundle.meta.task == "tongs"


def _tag_settings(st: PerceptionSettings):
    return st.tongs if st.tag_size is None else st.tongs.model_copy(update={"tag_size": st.tag_size})


def _tag_detections(bundle: Bundle, st: PerceptionSettings, on_frame, on_tags=None,
                    poses: bool = True) -> tuple[list[list], list[str]]:
    """Tags per frame (ROI-tracked AprilTag detection, :class:`TagDetection` lists) and warnings; without
    ``poses`` the tags have no final poses yet (:class:`studio.perception.tongs.TagPoser` gives them)."""
    from studio.perception.tongs import detect_tag_sequence

    return detect_tag_sequence(bundle, _tag_settings(st), on_frame=on_frame, on_tags=on_tags, poses=poses)


def _tags_result(bundle: Bundle, st: PerceptionSettings, detected: tuple[list[list], list[str]]
                 ) -> tuple[list[list[dict]], dict | None, list[str]]:
    """The tag stage's result from :func:`_tag_detections`: tags as dicts, the tongs' state (when its tags
    are seen) and the warnings of both."""
    from studio.perception.tongs import tongs_state

    tags, warn = detected[0], detected[1]
    result = tongs_state(tags, _tag_settings(st), bundle.meta.T_world_camera, bundle.meta.fps)
    warnings = warn + [w for w in result.warnings if w not in warn]
    out = detected[2] if len(detected) > 2 else [_tag_dicts(frame) for frame in tags]
    seen = result.valid.any()
    return out, (result.to_json() if seen else None), warnings


def _tag_dicts(frame: list) -> list[dict]:
    """One frame's tags as :func:`extract` reports them (JSON-ready dicts, rounded)."""
    return [{"id": t.id, "corners": np.round(t.corners, 3).tolist(),
             "T_camera_tag": None if t.T_camera_tag is None else np.round(t.T_camera_tag, 6).tolist(),
             "refined_with_depth": bool(t.refined_with_depth)} for t in frame]


def _detect_tags(bundle: Bundle, st: PerceptionSettings, on_frame) -> tuple[list[list[dict]], dict | None, list[str]]:
    """Tags per frame and the tongs' state when its tags are seen (:func:`_tags_result`)."""
    return _tags_result(bundle, st, _tag_detections(bundle, st, on_frame))


def _depth_crop(bundle: Bundle, k: int, x0: int, y0: int, x1: int, y1: int, step: int) -> np.ndarray | None:
    """``bundle.depth(k)[y0:y1:step, x0:x1:step]`` (m, NaN = none) converting only the crop."""
    raw = bundle.depth_raw(k)
    if raw is None:
        return None
    r = raw[y0:y1:step, x0:x1:step]
    d = r.astype(np.float32) * np.float32(bundle.meta.depth_scale)
    d[r == 0] = np.nan
    return d


def hand_object_gaps(bundle: Bundle, hand_world: np.ndarray, hand_boxes, object_boxes, windows, step: int = 2,
                     every: int = 1, memo: dict[int, float] | None = None) -> np.ndarray:
    """Per frame (every ``every``-th inside ``windows``; NaN elsewhere): distance (m) from the hand's world
    point to the nearest depth point inside the object box but outside the hand box.

    ``memo`` (frame -> gap) holds frames computed before with the same points, boxes and ``step``; new
    frames are added to it."""
    gaps = np.full(len(hand_boxes), np.nan)
    for s, e in windows:
        for k in range(s, e + 1, every):
            if memo is not None and k in memo:
                gaps[k] = memo[k]
                continue
            gaps[k] = _gap(bundle, k, hand_world[k], hand_boxes[k], object_boxes[k], step)
            if memo is not None:
                memo[k] = float(gaps[k])
    return gaps


def _gap(bundle: Bundle, k: int, p: np.ndarray, hb, ob, step: int) -> float:
    """Frame ``k`` of :func:`hand_object_gaps` (NaN when unknown)."""
    if ob is None or not bundle.has_depth or not np.all(np.isfinite(p)):
        return float("nan")
    x0, y0, x1, y1 = (int(v) for v in ob)
    sub = _depth_crop(bundle, k, x0, y0, x1, y1, step)
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    if hb is not None:
        sub[(u >= hb[0]) & (u < hb[2]) & (v >= hb[1]) & (v < hb[3])] = np.nan
    ok = np.isfinite(sub)
    if not ok.any():
        return float("nan")
    z = sub[ok]
    K = bundle.meta.K
    pc = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * z, (v[ok] - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pw = pc @ bundle.meta.T_world_camera[:3, :3].T + bundle.meta.T_world_camera[:3, 3]
    return float(np.min(np.linalg.norm(pw - p, axis=1)))


def extract(bundle: Bundle, settings: PerceptionSettings | None = None, annotations: dict | None = None,
            cache: StageCache | None = None, on_progress: Callable[[str, int], None] | None = None,
            preload_frames: bool = True, frame_cache: bool = True, parallel: bool = True) -> Extraction:
    """Run perception on ``bundle``. Deterministic for the same bundle, settings and annotations.

    ``annotations``: ``{"contact_windows": [[s, e], ...] | None, "box_overrides": {"hand": {frame: box},
    "object": {frame: box}}}``. ``on_progress(stage, frames_done)`` reports long stages (from two threads
    when the hands and tags stages run together). ``preload_frames``: :func:`preload` first (with the
    decoded-frame cache unless ``frame_cache`` is False). ``parallel``: run the hands and tags stages at
    the same time (the result is the same either way).
    """
    st = settings or PerceptionSettings()
    if hasattr(st, "perception") and not hasattr(st, "hands"):   # the whole studio Settings: its perception part
        st = st.perception
    ann = annotations or {}
    cache = cache or StageCache()
    fp = bundle_fingerprint(bundle)
    n = len(bundle)
    timing: dict[str, float] = {}
    warnings: list[str] = []
    t_all, c_all = time.perf_counter(), time.process_time()

    def progress(stage):
        count = [0]

        def tick(*_a, **_k):
            count[0] += 1
            if on_progress:
                on_progress(stage, count[0])
        return tick

    if preload_frames:     # decoding overlaps the detectors (they wait for frames not decoded yet)
        t0 = time.perf_counter()
        preload(bundle, frame_cache=frame_cache, wait=False)
        timing["decode_s"] = round(time.perf_counter() - t0, 4)

    hand_settings = st.hands.model_copy(update={"keep_masks": False})
    # the 3D contact model reads the object's pixels (its mask over the box: box-sized, kept with each detection)
    obj_settings = st.objects.model_copy(update={"keep_masks": True}) if (
        st.contact.model == "3d" and bundle.has_depth) else st.objects
    hands_key = _key(fp, hand_settings.model_dump())

    def timed(name: str, fn: Callable[[], Any]) -> Callable[[], Any]:
        def run():
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn()
            finally:
                timing[f"{name}_s"] = round(time.perf_counter() - t0, 4)
                timing[f"{name}_cpu_s"] = round(time.thread_time() - c0, 4)   # this thread's CPU only
        return run

    # the worker process (when started and the frames are in the decoded-frame cache) takes the tag stage
    # (streaming each frame's tags to the object detector here), or else the hands' per-frame work from the
    # last frame backwards until this process, working forwards, meets it; without it the tag stage runs in
    # a thread. (Not both: a task queued behind the tags could not be taken back, and this process would
    # wait for it.)
    from studio.io.bundle import bundle_spec

    pool = worker_pool() if parallel else None
    spec = bundle_spec(bundle) if pool is not None else None
    pool = pool if spec is not None else None
    wants_tags = _wants_tags(bundle, st)
    tags_key = _key(fp, st.tongs.model_dump(), st.tag_size)
    tag_fut = tag_stream = None
    if wants_tags and pool is not None and not cache.has("tags", tags_key):
        # the worker streams each frame's tags: the object detector reads them as they come, and the
        # worker and this process share their posing
        from studio.perception.tongs import TagPoser

        poser = TagPoser(bundle.meta, _tag_settings(st), bundle.has_depth)
        tag_stream = _TagStream(n, lambda dets, k: poser(dets, bundle.depth_raw(k) if poser.refine else None),
                                progress("tags"))
        try:
            tag_stream.fut = tag_fut = pool.submit(_tags_in_worker, spec, st, tag_stream.dir)
        except Exception:   # noqa: BLE001 - a broken or shut-down pool: the thread below
            tag_stream.close()
            tag_fut = pool = tag_stream = None

    def tags_stage():
        def compute():
            if tag_stream is not None:
                try:
                    frames, warn, (w_s, c_s) = tag_stream.detections()
                    timing["tags_worker_s"], timing["tags_worker_cpu_s"] = round(w_s, 4), round(c_s, 4)
                    timing["tags_posed_here"] = round(tag_stream.posed_here / max(1, -(-n // _TAG_CHUNK)), 3)
                    return _tags_result(bundle, st, (frames, warn, [tag_stream[k] for k in range(n)]))
                except _TagsFailed:      # the worker failed: here instead
                    pass
                finally:
                    tag_stream.close()
            return _detect_tags(bundle, st, progress("tags"))
        return cache.get_or_run("tags", tags_key, compute)

    run_hands = timed("hands", lambda: cache.get_or_run(
        "hands", hands_key, lambda: detect_hands(bundle, hand_settings, on_frame=progress("hands"),
                                                 workers=pool if tag_fut is None else None)))
    run_tags = timed("tags", tags_stage)
    tags = tongs = None
    early_objects = None
    if not wants_tags and pool is not None and not cache.has("hands", hands_key):
        # With the worker preparing hand frames, the object tracker runs here meanwhile: it reads a hand box
        # only now and then, and such a read detects the hands up to that frame (the same boxes either way)
        t0, c0 = time.perf_counter(), time.thread_time()
        stream = hand_stream(bundle, hand_settings, on_frame=progress("hands"), workers=pool)
        try:
            hand_over_early = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("hand", {}).items()}
            obj_over_early = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("object", {}).items()}
            t1 = time.perf_counter()
            early_objects = detect_objects(bundle, obj_settings, hand_boxes=_LazyBoxes(stream, n, hand_over_early),
                                           keyframes=obj_over_early or None, tags=None, on_frame=progress("objects"))
            timing["objects_with_hands_s"] = round(time.perf_counter() - t1, 4)
            hands, hand_warn = stream.finish()
        except _HandsFailed as e:
            raise e.error from None
        finally:
            stream.close()
        cache.misses.append("hands")
        cache.put("hands", hands_key, (hands, hand_warn))
        timing["hands_s"] = round(time.perf_counter() - t0, 4)
        timing["hands_cpu_s"] = round(time.thread_time() - c0, 4)
    elif not wants_tags:
        hands, hand_warn = run_hands()
    elif not parallel:
        hands, hand_warn = run_hands()
        tags, tongs, tag_warn = run_tags()
    elif tag_fut is not None:
        try:
            hands, hand_warn = run_hands()
        except BaseException:
            tag_fut.cancel()
            try:
                tag_fut.result()     # nothing of this extraction is left running in the worker
            except BaseException:   # noqa: BLE001 - the hands' error is the one to report
                pass
            if tag_stream is not None:
                tag_stream.close()
            raise
        if bundle.has_depth and not tag_fut.done():      # while the worker finishes the tags: the table plane
            cache.get_or_run("table", _key(fp), lambda: _table(bundle))
        if tag_stream is None:
            tags, tongs, tag_warn = run_tags()
        # else the object detector reads the streamed tags; the stage is completed after it
    else:       # independent stages: the tag detector drops the GIL while it runs
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="studio-tags") as ex:
            fut = ex.submit(run_tags)
            try:
                hands, hand_warn = run_hands()
            finally:
                tag_result = fut.result()      # waits (and re-raises) even when the hands stage failed
        tags, tongs, tag_warn = tag_result
    warnings += hand_warn
    streamed = tag_stream is not None and tags is None
    tag_warn_at = len(warnings)       # the tags' warnings go here, as in a run without the stream
    if tags is not None:
        warnings += tag_warn

    hand_over = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("hand", {}).items()}
    obj_over = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("object", {}).items()}
    hands = list(hands)
    for k, box in hand_over.items():
        if 0 <= k < n:
            hands[k] = HandDetection(box=np.asarray(box, float), score=1.0)   # re-lifted from the box centre
    hand_boxes = [None if h is None else _box_list(h.box) for h in hands]

    def run_objects(tag_list):
        return cache.get_or_run(
            "objects", _key(fp, obj_settings.model_dump(), hand_boxes, obj_over, tag_list is not None),
            lambda: early_objects if early_objects is not None else detect_objects(
                bundle, obj_settings, hand_boxes=hand_boxes, keyframes=obj_over or None, tags=tag_list,
                on_frame=progress("objects")))

    t0 = time.perf_counter()
    try:
        objects, obj_warn = run_objects(tag_stream if streamed else tags)
    except _TagsFailed:          # the worker's stream broke: the tags from this process, then the objects
        tags, tongs, tag_warn = run_tags()
        objects, obj_warn = run_objects(tags)
    except BaseException:
        if tag_stream is not None:
            tag_stream.close()
        raise
    timing["objects_s"] = round(time.perf_counter() - t0, 4)
    if streamed:
        if tags is None:
            tags, tongs, tag_warn = run_tags()
        tag_stream.close()          # (also when another extraction filled the tags' cache first)
        warnings[tag_warn_at:tag_warn_at] = tag_warn
    warnings += obj_warn
    object_boxes = [None if o is None else _box_list(o.box) for o in objects]

    # what follows the detectors and does not depend on the contact settings is cached by its inputs
    T_world_camera = bundle.meta.T_world_camera
    t0 = time.perf_counter()
    hands_in = _key(hands_key, sorted((k, list(map(float, b))) for k, b in hand_over.items()))
    hand_z = cache.get_or_run("hand_z", hands_in, lambda: _hand_depths(bundle, hands))
    timing["hand_depth_s"] = round(time.perf_counter() - t0, 4)
    t0 = time.perf_counter()
    handpose = cache.get_or_run("handpose", _key(hands_in, st.handpose.model_dump()),
                                lambda: _hand_poses(bundle, hands, st))
    timing["handpose_s"] = round(time.perf_counter() - t0, 4)
    if handpose is not None and not bundle.has_depth and NO_DEPTH_WARNING not in warnings:
        warnings.append("no depth: the hand's keypoints stay 2D (no 3D keypoints and no gripper pose from the "
                        "hand); record with a depth camera for them")     # hands from a detector that did not say so
    t0 = time.perf_counter()
    hand_pts = [None if h is None else h.grasp_point_camera for h in hands]     # camera frame, m
    use_3d = st.contact.model == "3d" and bundle.has_depth and tongs is None
    if use_3d:      # the 3D contact model: the proximity cue from depth, cached by its inputs
        track = cache.get_or_run("proximity", _key(hands_in, hand_boxes, object_boxes, _proximity_settings(st)),
                                 lambda: _proximity(bundle, cache, fp, hand_boxes, object_boxes, objects, hand_z, st))
        timing["proximity_s"] = round(time.perf_counter() - t0, 4)
        detected, signals, c_warn = contacts_3d(ContactInputs(
            hand_boxes, object_boxes, hand_z, bundle.meta.K[0, 0], hand_pts, track,
            depth_at=bundle.depth_view, K=bundle.meta.K), st.contact)
    else:
        detected, signals, c_warn = contact_windows(hand_boxes, object_boxes, st.contact, hand_z,
                                                    bundle.meta.K[0, 0], hand_points_m=hand_pts, K=bundle.meta.K,
                                                    depth_at=bundle.depth_view if bundle.has_depth else None)
        signals["model"] = "boxes"
    timing["contact_s"] = round(time.perf_counter() - t0, 4)
    if st.contact.max_gap_m > 0 and detected and bundle.has_depth and tongs is None and not use_3d:
        t0 = time.perf_counter()
        lift_key = _key(hands_in, st.trajectory.model_dump())
        pts = cache.get_or_run("hand_points", lift_key, lambda: lift_hands(
            hands, bundle.depth_view, bundle.meta.K, T_world_camera, st.trajectory)[0])
        gap_key = _key(lift_key, hand_boxes, object_boxes)
        memo = cache.get_or_run("gaps", gap_key, dict)
        before = len(memo)
        gaps = hand_object_gaps(bundle, pts, hand_boxes, object_boxes, detected, memo=memo)
        if len(memo) != before:
            cache.put("gaps", gap_key, memo)
        detected, p_warn = filter_by_proximity(detected, gaps, st.contact.max_gap_m)
        warnings += p_warn
        signals["hand_object_gap_m"] = [None if not np.isfinite(g) else round(float(g), 4) for g in gaps]
        timing["gaps_s"] = round(time.perf_counter() - t0, 4)
    if tongs is not None:     # the tool, not the hand, touches the object: its closing gives the windows
        signals["overlap_windows_hand"] = detected
        detected = [list(w) for w in tongs["contact_windows"]]
        c_warn = [w for w in c_warn if "never overlap" not in w]
    warnings += c_warn
    user_windows = ann.get("contact_windows")
    windows = [list(map(int, w)) for w in user_windows] if user_windows is not None else detected

    t0 = time.perf_counter()
    # depth views convert only the patches read around the hand (bundle.depth converts whole frames)
    traj = build_trajectory(hands, bundle.depth_view, bundle.meta.K, T_world_camera, windows, st.trajectory,
                            object_boxes=object_boxes, handpose=handpose)
    if traj.hand_points is not None:        # where each frame's grasp point came from (keypoints / detector)
        signals["grasp_point"] = traj.hand_points.summary()
    if tongs is not None:     # the tongs' tool-centre point is the grasp point
        from studio.perception.trajectory import phases as phase_labels

        tcp = np.array([np.full(3, np.nan) if T is None else np.asarray(T)[:3, 3] for T in tongs["T_world_tcp"]])
        traj.world = tcp
        traj.phase = phase_labels(n, windows)
    timing["trajectory_s"] = round(time.perf_counter() - t0, 4)
    for s, e in windows:
        missing = [k for k in range(s, e + 1) if not np.all(np.isfinite(traj.world[k]))]
        if len(missing) == e - s + 1:
            warnings.append(f"contact window [{s}, {e}]: no 3D grasp point in any frame (no hand or no depth); "
                            "the plan cannot use this window until the hand box or depth is fixed")
        elif missing:
            warnings.append(f"contact window [{s}, {e}]: no 3D grasp point in {len(missing)} frame(s) "
                            f"(first {missing[0]}); they are interpolated for planning")
    if traj.depth_from_neighbour:
        warnings.append(f"depth missing at the grasp point in {len(traj.depth_from_neighbour)} frame(s); "
                        "read from neighbouring frames")

    t0 = time.perf_counter()
    plane = cache.get_or_run("table", _key(fp), lambda: _table(bundle)) if bundle.has_depth else None
    timing["table_s"] = round(time.perf_counter() - t0, 4)
    if preload_frames and frame_cache:      # the stages read every frame: the cache is (nearly) complete
        bundle.write_frame_cache()
    timing["worker"] = 1.0 if pool is not None else 0.0       # the worker process took part
    timing["total_s"] = round(time.perf_counter() - t_all, 4)
    timing["cpu_s"] = round(time.process_time() - c_all, 4)
    timing["fps"] = round(n / max(timing["total_s"], 1e-9), 1)
    return Extraction(n_frames=n, fps=bundle.meta.fps, hand=hands, hand_boxes=hand_boxes, object_boxes=object_boxes,
                      object_sources=[None if o is None else o.source for o in objects], tags=tags,
                      contact_windows=windows, detected_contact_windows=detected, signals=signals,
                      trajectory_world=traj.world, phase=traj.phase,
                      table_height=None if plane is None else round(plane.height, 4),
                      warnings=list(dict.fromkeys(warnings)), timing=timing, tongs=tongs, handpose=handpose)


def _hand_poses(bundle: Bundle, hands: list[HandDetection | None], st: PerceptionSettings):
    """The hand-pose stage (:mod:`studio.perception.handpose.stage`) when any hand has keypoints, else None:
    the keypoints in 3D (world) and the gripper read from them, per frame."""
    if not st.handpose.enabled or not any(h is not None and h.keypoints is not None for h in hands):
        return None
    from studio.perception.handpose.stage import hand_poses

    return hand_poses([None if h is None else h.keypoints for h in hands],
                      [None if h is None else h.handedness for h in hands],
                      bundle.depth_view if bundle.has_depth else None, bundle.meta.K, bundle.meta.T_world_camera,
                      st.handpose)


def _proximity_settings(st: PerceptionSettings) -> dict:
    c = st.contact
    return {"band": c.hand_band_m, "clear": c.table_clear_m, "step": c.sample_px, "touch": c.touch_m}


def _proximity(bundle: Bundle, cache: StageCache, fp: dict, hand_boxes, object_boxes, objects, hand_z,
               st: PerceptionSettings):
    """The 3D contact model's proximity track (:func:`studio.perception.contact.proximity_track`): the hand's
    depth blob against the object's surface points above the table plane."""
    plane = cache.get_or_run("table", _key(fp), lambda: _table(bundle))
    cam_plane = None if plane is None else CameraPlane.from_world(plane, bundle.meta.T_world_camera)
    c = st.contact
    hands = DepthBlobHands(bundle.depth_view, bundle.meta.K, hand_boxes, hand_z, cam_plane, c.hand_band_m,
                           c.table_clear_m, c.sample_px)
    masks = [None if o is None or o.mask is None else
             ObjectMask(np.asarray(o.mask, bool), int(np.floor(o.box[0])), int(np.floor(o.box[1]))) for o in objects]
    return proximity_track(bundle.depth_view, bundle.meta.K, hands, hand_boxes, object_boxes, cam_plane,
                           c.table_clear_m, c.sample_px, object_masks=masks, touch_within_m=c.touch_m)


def _hand_depths(bundle: Bundle, hands: list[HandDetection | None]) -> list[float | None]:
    """Camera z (m) of the hand per frame: its grasp point's, else the depth at its box centre."""
    out: list[float | None] = []
    for k, h in enumerate(hands):
        if h is None:
            out.append(None)
        elif h.grasp_point_camera is not None:
            out.append(float(h.grasp_point_camera[2]))
        else:
            d = bundle.depth_view(k)
            out.append(None if d is None else robust_depth(d, 0.5 * (h.box[0] + h.box[2]),
                                                           0.5 * (h.box[1] + h.box[3]), 6, h.box))
    return out


def _table(bundle: Bundle):
    """The table plane (world) from four depth frames spread over the bundle."""
    n = len(bundle)
    idx = np.linspace(0, n - 1, min(4, n)).astype(int)
    return table_plane([bundle.depth(int(i)) for i in idx], bundle.meta.K, bundle.meta.T_world_camera)
