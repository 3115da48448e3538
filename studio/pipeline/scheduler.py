"""The detector stages of one extraction (hands, tags, objects) and the ways they are scheduled.

Four schedules, one result (tested: ``tests/test_pipeline.py``):

- ``in process``: one stage after another (``parallel=False``, or no tags wanted and no worker);
- ``tag thread``: the tag stage in a thread beside the hands (the tag detector drops the GIL);
- ``hands + worker``: no tags wanted; the worker process (:mod:`studio.pipeline.workers`) prepares hand
  frames from the last frame backwards while this process works forwards, and the object tracker runs here
  meanwhile on hand boxes detected as it reads them (:class:`studio.pipeline.streams.LazyBoxes`);
- ``streamed tags``: the worker detects the tags and streams them (:class:`studio.pipeline.streams.TagStream`)
  to the object detector here while this process does the hands; a worker that fails or dies leaves the
  tag stage to this process, with the same result.

Not both worker uses in one call: a task queued behind the tags could not be taken back, and this process
would wait for it. Every stage goes through the :class:`studio.pipeline.cache.StageCache` by a key of its
inputs, and is timed through :func:`studio.pipeline.timing.timed`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from studio.io.bundle import Bundle
from studio.perception.hands import HandDetection, detect_hands, hand_stream
from studio.perception.objects import detect_objects
from studio.pipeline.cache import StageCache, _key, bundle_fingerprint
from studio.pipeline.extraction import _box_list
from studio.pipeline.stages import _table
from studio.pipeline.tags import _detect_tags, _tag_settings, _tags_result, _wants_tags
from studio.pipeline.streams import _TAG_CHUNK, _HandsFailed, _LazyBoxes, _tags_in_worker, _TagsFailed, _TagStream
from studio.pipeline.timing import timed
from studio.pipeline.workers import worker_pool
from studio.settings import PerceptionSettings

Progress = Callable[[str], Callable[..., None]]   # stage name -> a per-frame tick


@dataclass
class Run:
    """The inputs and bookkeeping of one :func:`studio.pipeline.extract` call shared by its stages."""

    bundle: Bundle
    st: PerceptionSettings
    cache: StageCache
    on_progress: Callable[[str, int], None] | None = None
    timing: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.fp = bundle_fingerprint(self.bundle)
        self.n = len(self.bundle)

    def progress(self, stage: str) -> Callable[..., None]:
        """A tick to call once per frame of ``stage``: reports ``on_progress(stage, frames done)``."""
        count = [0]

        def tick(*_a, **_k):
            count[0] += 1
            if self.on_progress:
                self.on_progress(stage, count[0])
        return tick


@dataclass
class Detections:
    """What the detector stages give: hands (user boxes applied), objects, tags and their warnings in the
    order a sequential run reports them (hands, tags, objects)."""

    hands: list[HandDetection | None]
    hand_boxes: list[list[float] | None]
    objects: list[Any]
    object_boxes: list[list[float] | None]
    tags: list[list[dict]] | None
    tongs: dict | None
    warnings: list[str]
    hands_key: str          # the hands stage's cache key (the later hand stages key on it)
    worker: bool            # the worker process took part


class _Detectors:
    """One call's detector stages with the schedule chosen for it (see the module docstring)."""

    def __init__(self, run: Run, hand_over: dict[int, Any], obj_over: dict[int, Any], parallel: bool):
        b, st = run.bundle, run.st
        self.run, self.hand_over, self.obj_over, self.parallel = run, hand_over, obj_over, parallel
        self.hand_settings = st.hands.model_copy(update={"keep_masks": False})
        # the 3D contact model reads the object's pixels (its mask over the box: box-sized, kept with each detection)
        self.obj_settings = st.objects.model_copy(update={"keep_masks": True}) if (
            st.contact.model == "3d" and b.has_depth) else st.objects
        self.hands_key = _key(run.fp, self.hand_settings.model_dump())
        self.tags_key = _key(run.fp, st.tongs.model_dump(), st.tag_size)
        self.wants_tags = _wants_tags(b, st)
        from studio.io.bundle import bundle_spec

        pool = worker_pool() if parallel else None
        spec = bundle_spec(b) if pool is not None else None
        self.pool = pool if spec is not None else None
        self.stream: _TagStream | None = None
        if self.wants_tags and self.pool is not None and not run.cache.has("tags", self.tags_key):
            self._start_tag_stream(spec)

    def _start_tag_stream(self, spec: tuple) -> None:
        """The worker streams each frame's tags: the object detector reads them as they come, and the
        worker and this process share their posing."""
        from studio.perception.tongs import TagPoser

        b, st = self.run.bundle, self.run.st
        poser = TagPoser(b.meta, _tag_settings(st), b.has_depth)
        stream = _TagStream(self.run.n, lambda dets, k: poser(dets, b.depth_raw(k) if poser.refine else None),
                            self.run.progress("tags"))
        try:
            stream.fut = self.pool.submit(_tags_in_worker, spec, st, stream.dir)
        except Exception:   # noqa: BLE001 - a broken or shut-down pool: the thread schedule instead
            stream.close()
            self.pool = None
            return
        self.stream = stream

    # -- the stages ---------------------------------------------------------------------------------
    def hands(self) -> tuple[list, list[str]]:
        """The hands stage in this thread (the worker shares its frames when it is not busy with tags)."""
        r = self.run
        with timed(r.timing, "hands", cpu=True):
            return r.cache.get_or_run("hands", self.hands_key, lambda: detect_hands(
                r.bundle, self.hand_settings, on_frame=r.progress("hands"),
                workers=self.pool if self.stream is None else None))

    def tags(self) -> tuple[list[list[dict]], dict | None, list[str]]:
        """The tag stage: from the worker's stream when there is one (until it fails), else here."""
        r = self.run

        def compute():
            if self.stream is not None:
                try:
                    frames, warn, (w_s, c_s) = self.stream.detections()
                    r.timing["tags_worker_s"], r.timing["tags_worker_cpu_s"] = round(w_s, 4), round(c_s, 4)
                    r.timing["tags_posed_here"] = round(self.stream.posed_here / max(1, -(-r.n // _TAG_CHUNK)), 3)
                    return _tags_result(r.bundle, r.st, (frames, warn, [self.stream[k] for k in range(r.n)]))
                except _TagsFailed:      # the worker failed: here instead
                    pass
                finally:
                    self.stream.close()
            return _detect_tags(r.bundle, r.st, r.progress("tags"))
        with timed(r.timing, "tags", cpu=True):
            return r.cache.get_or_run("tags", self.tags_key, compute)

    def objects(self, hand_boxes: list, tag_list: Any, early: Any = None) -> tuple[list, list[str]]:
        """The object stage on the hand boxes (and the tags, a list or the stream); ``early``: its result
        computed beside the hands already."""
        r = self.run
        return r.cache.get_or_run(
            "objects", _key(r.fp, self.obj_settings.model_dump(), hand_boxes, self.obj_over, tag_list is not None),
            lambda: early if early is not None else detect_objects(
                r.bundle, self.obj_settings, hand_boxes=hand_boxes, keyframes=self.obj_over or None, tags=tag_list,
                on_frame=r.progress("objects")))

    # -- the schedules ------------------------------------------------------------------------------
    def hands_beside_objects(self) -> tuple[list, list[str], Any]:
        """``hands + worker``: with the worker preparing hand frames, the object tracker runs here meanwhile:
        it reads a hand box only now and then, and such a read detects the hands up to that frame (the same
        boxes either way). Returns the hands, their warnings and the objects."""
        r = self.run
        with timed(r.timing, "hands", cpu=True):
            stream = hand_stream(r.bundle, self.hand_settings, on_frame=r.progress("hands"), workers=self.pool)
            try:
                with timed(r.timing, "objects_with_hands"):
                    objects = detect_objects(r.bundle, self.obj_settings,
                                             hand_boxes=_LazyBoxes(stream, r.n, self.hand_over),
                                             keyframes=self.obj_over or None, tags=None,
                                             on_frame=r.progress("objects"))
                hands, hand_warn = stream.finish()
            except _HandsFailed as e:
                raise e.error from None
            finally:
                stream.close()
            r.cache.misses.append("hands")
            r.cache.put("hands", self.hands_key, (hands, hand_warn))
        return hands, hand_warn, objects

    def hands_before_streamed_tags(self) -> tuple[list, list[str]]:
        """``streamed tags``: the hands here while the worker streams the tags; on a hands failure nothing
        of this extraction is left running in the worker."""
        r, fut = self.run, self.stream.fut
        try:
            hands = self.hands()
        except BaseException:
            fut.cancel()
            try:
                fut.result()
            except BaseException:   # noqa: BLE001 - the hands' error is the one to report
                pass
            self.stream.close()
            raise
        if r.bundle.has_depth and not fut.done():      # while the worker finishes the tags: the table plane
            r.cache.get_or_run("table", _key(r.fp), lambda: _table(r.bundle))
        return hands

    def hands_and_tags_in_threads(self) -> tuple[tuple[list, list[str]], tuple]:
        """``tag thread``: independent stages; the tag detector drops the GIL while it runs."""
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="studio-tags") as ex:
            fut = ex.submit(self.tags)
            try:
                hands = self.hands()
            finally:
                tags = fut.result()      # waits (and re-raises) even when the hands stage failed
        return hands, tags

    def run_all(self) -> Detections:
        """Every detector stage in the schedule of this call."""
        r = self.run
        tags = tongs = early = None
        tag_warn: list[str] = []
        if not self.wants_tags and self.pool is not None and not r.cache.has("hands", self.hands_key):
            hands, hand_warn, early = self.hands_beside_objects()
        elif not self.wants_tags:
            hands, hand_warn = self.hands()
        elif not self.parallel:
            hands, hand_warn = self.hands()
            tags, tongs, tag_warn = self.tags()
        elif self.stream is not None:
            hands, hand_warn = self.hands_before_streamed_tags()
            # the object detector reads the streamed tags; the stage is completed after it
        else:
            (hands, hand_warn), (tags, tongs, tag_warn) = self.hands_and_tags_in_threads()
        warnings = list(hand_warn)
        streamed = self.stream is not None and tags is None
        tag_warn_at = len(warnings)       # the tags' warnings go here, as in a run without the stream
        if tags is not None:
            warnings += tag_warn

        hands = list(hands)
        for k, box in self.hand_over.items():
            if 0 <= k < r.n:
                hands[k] = HandDetection(box=np.asarray(box, float), score=1.0)   # re-lifted from the box centre
        hand_boxes = [None if h is None else _box_list(h.box) for h in hands]
        with timed(r.timing, "objects"):
            try:
                objects, obj_warn = self.objects(hand_boxes, self.stream if streamed else tags, early)
            except _TagsFailed:          # the worker's stream broke: the tags from this process, then the objects
                tags, tongs, tag_warn = self.tags()
                objects, obj_warn = self.objects(hand_boxes, tags, early)
            except BaseException:
                if self.stream is not None:
                    self.stream.close()
                raise
        if streamed:
            if tags is None:
                tags, tongs, tag_warn = self.tags()
            self.stream.close()          # (also when another extraction filled the tags' cache first)
            warnings[tag_warn_at:tag_warn_at] = tag_warn
        warnings += obj_warn
        object_boxes = [None if o is None else _box_list(o.box) for o in objects]
        return Detections(hands, hand_boxes, objects, object_boxes, tags, tongs, warnings, self.hands_key,
                          self.pool is not None)


def detect(run: Run, hand_over: dict[int, Any], obj_over: dict[int, Any], parallel: bool = True) -> Detections:
    """The hands, tags and objects of ``run.bundle`` with the user's box overrides (``{frame: box}``,
    pixels): a hand override replaces that frame's hand, object overrides are the tracker's keyframes.
    ``parallel`` False: one stage after another in this thread (the same result)."""
    return _Detectors(run, hand_over, obj_over, parallel).run_all()
