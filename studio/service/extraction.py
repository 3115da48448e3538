"""Extraction of a session: :func:`studio.pipeline.extract` on the session's bundle, settings and edits, its
stage cache in ``<id>/cache`` and the last result in ``<id>/cache/extraction.json`` keyed by its inputs.
"""



from __future__ import annotations

import fcntl
import json
import time
from dataclasses import dataclass
from typing import Any, Callable

from studio.annotations import pipeline_annotations
from studio.hashing import cache_key
from studio.io.atomic import write_json_atomic
from studio.service.ids import SessionNotFound, json_safe, with_camera
from studio.service.folders import EXTRACTION, SessionFolders


@dataclass
class ExtractionRun:
    """One extraction of a session: the result, its JSON, the inputs' key and how long it took (s)."""

    extraction: Any  # studio.pipeline.Extraction (None when served from extraction.json)
    json: dict | None
    key: str
    version: int
    seconds: float
    cached: bool



class SessionExtraction(SessionFolders):
    """A session's extraction (:class:`studio.service.store.SessionStore`'s pipeline half)."""

    def settings(self, session_id: str, ann: dict | None = None):
        """The session's :class:`studio.settings.Settings` (its annotations' partial settings over the defaults)."""
        from studio.settings import parse_settings

        ann = self.annotations(session_id) if ann is None else ann
        return parse_settings(ann.get("settings") or {})

    def extraction_key(self, bundle, settings, ann: dict) -> str:
        """A hash of exactly what an extraction depends on: bundle content, perception settings, user edits."""
        from studio.pipeline import RESULT_VERSION, bundle_fingerprint

        return cache_key(RESULT_VERSION, bundle_fingerprint(bundle), settings.perception.model_dump(),
                     pipeline_annotations(ann))

    def extract(self, session_id: str, bundle=None, ann: dict | None = None, preload: bool = True,
                on_progress: Callable[[str, int], None] | None = None, write_json: bool = True) -> ExtractionRun:
        """Run :func:`studio.pipeline.extract` on the session (cache in ``<id>/cache``), write ``extraction.json``.

        ``bundle``: the session's bundle as opened (e.g. with its frames preloaded; give ``preload=False``
        then); the camera override of ``ann`` is applied to it here. ``ann``: the annotations to use (default:
        the current ones). Runs of one session are serialised (they share the cache folder). With
        ``write_json`` False the result's JSON is left to :meth:`save_extraction` (``run.json`` is None).
        """
        from studio.pipeline import StageCache, extract

        ann = self.annotations(session_id) if ann is None else ann
        settings = self.settings(session_id, ann)
        cache_dir = self.cache_dir(session_id)
        own = bundle is None
        base = self.open_bundle(session_id) if own else bundle
        try:
            b = with_camera(base, ann.get("camera"))
            key = self.extraction_key(b, settings, ann)
            with self._thread_lock(session_id, self._extract_locks):
                cache_dir.mkdir(parents=True, exist_ok=True)
                with open(cache_dir / ".extract.lock", "a+") as lf:
                    fcntl.flock(lf.fileno(), fcntl.LOCK_EX)
                    try:
                        t0 = time.perf_counter()
                        ex = extract(b, settings.perception, pipeline_annotations(ann), cache=StageCache(cache_dir),
                                     on_progress=on_progress, preload_frames=preload)
                        seconds = time.perf_counter() - t0
                    finally:
                        fcntl.flock(lf.fileno(), fcntl.LOCK_UN)
        finally:
            if own:
                base.close()
        run = ExtractionRun(extraction=ex, json=None, key=key, version=int(ann.get("version", 0)), seconds=seconds,
                            cached=False)
        if write_json:
            self.save_extraction(session_id, run)
        return run

    def save_extraction(self, session_id: str, run: ExtractionRun) -> dict:
        """Write ``run``'s JSON to ``<id>/cache/extraction.json`` (keyed by its inputs); return the JSON."""
        if run.json is None:
            run.json = json_safe(run.extraction.to_json())
        try:
            write_json_atomic(self.cache_dir(session_id) / EXTRACTION, {"key": run.key, "version": run.version,
                                                                        "result": run.json})
        except (OSError, SessionNotFound):  # a full disk or a deleted session must not lose the result
            pass
        return run.json

    def extraction(self, session_id: str) -> ExtractionRun:
        """The extraction of the current annotations: from ``extraction.json`` when its inputs' key matches
        (the studio page writes it after every run), else computed now (:meth:`extract`)."""
        ann = self.annotations(session_id)
        settings = self.settings(session_id, ann)
        bundle = with_camera(self.open_bundle(session_id), ann.get("camera"))
        try:
            key = self.extraction_key(bundle, settings, ann)
        finally:
            bundle.close()
        t0 = time.perf_counter()
        try:
            saved = json.loads((self.cache_dir(session_id) / EXTRACTION).read_text())
            if saved.get("key") == key:
                return ExtractionRun(extraction=None, json=saved["result"], key=key,
                                     version=int(ann.get("version", 0)), seconds=time.perf_counter() - t0, cached=True)
        except (OSError, ValueError, KeyError, AttributeError):
            pass
        return self.extract(session_id, ann=ann)
