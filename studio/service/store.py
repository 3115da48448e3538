"""The session store: one folder per demonstration, holding the bundle, the user's edits and their history.

Layout::

    <root>/<id>/bundle/            the demonstration bundle (see :mod:`studio.io.bundle`)
    <root>/<id>/annotations.json   the user's edits (below), rewritten atomically
    <root>/<id>/history.json       the edit history for undo / redo (below), rewritten atomically
    <root>/<id>/cache/             pipeline stage results (:class:`studio.pipeline.StageCache`) and the
                                   last extraction (``extraction.json``, keyed by its inputs)
    <root>/<id>/.lock              the file lock serialising writers across processes

``annotations.json``: the user's edits, described (fields, frames, units), checked and migrated from
earlier versions in :mod:`studio.annotations`.

User edits are inputs of the pipeline, never written into detector output: user contact windows replace
the detected ones, a hand box override replaces that frame's detection, object box overrides are keyframes
for the object tracker, the camera override patches the bundle's meta (:func:`with_camera`).

Every change goes through :meth:`SessionStore.patch` (or :meth:`~SessionStore.undo` /
:meth:`~SessionStore.redo`), which holds a per-session thread lock and an ``fcntl`` file lock, so concurrent
writers (threads, or the CLI and the server) never lose one another's updates; each change bumps
``version`` by one and is validated first (a bad edit changes nothing).

``history.json``: ``{"undo": [entry, ...], "redo": [entry, ...]}``, each entry ``{"label", "time",
"version", "before": {field: value}, "after": {field: value}}`` holding the whole old and new values of the
top-level fields the edit touched. Undo writes ``before`` back (as a new version), redo writes ``after``;
a new edit clears the redo list. Consecutive edits with the same ``coalesce`` key within
:data:`COALESCE_S` seconds (one slider drag) share one entry. The history is written before the
annotations: a crash between the two leaves at worst an entry whose undo changes nothing.

Session ids match ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$``: no dots, slashes or other path escapes.
Nothing here imports ``app``.
"""


from __future__ import annotations

import builtins
import copy
import fcntl
import json
import os
import shutil
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

from studio.annotations import apply_edit, check_edit, default_annotations, migrate, pipeline_annotations
from studio.errors import SessionError
from studio.hashing import cache_key
from studio.io.atomic import write_json_atomic
from studio.service.ids import (ID_RE, NothingToUndo, SessionExists, SessionNotFound, UploadError, UploadTooLarge,
                                VersionConflict, json_safe, validate_id, with_camera)
from studio.service.uploads import RECORDING_SUFFIXES, UploadLimits, _find_bundle_root, _id_from_filename, safe_unzip

ANNOTATIONS = "annotations.json"
HISTORY = "history.json"
BUNDLE = "bundle"
CACHE = "cache"
EXTRACTION = "extraction.json"
HISTORY_MAX = 500
COALESCE_S = 2.0  # edits with the same coalesce key this close together are one undo step




@dataclass(frozen=True)
class SessionInfo:
    """What the session list shows. ``frames``/``fps``/``width``/``height`` come from the bundle's meta."""

    id: str
    path: Path
    frames: int
    fps: float
    width: int
    height: int
    task: str | None
    object_prompt: str | None
    ground_truth: bool
    version: int
    modified: float

    def to_json(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["path"] = str(self.path)
        return d


@dataclass
class ExtractionRun:
    """One extraction of a session: the result, its JSON, the inputs' key and how long it took (s)."""

    extraction: Any  # studio.pipeline.Extraction (None when served from extraction.json)
    json: dict | None
    key: str
    version: int
    seconds: float
    cached: bool


Listener = Callable[[str, str, "dict | None"], None]


class SessionStore:
    """Sessions under ``root``. Thread-safe; several processes may share ``root`` (writers use a file lock).

    Listeners registered with :meth:`subscribe` are called as ``fn(event, session_id, annotations)`` after
    ``"created"``, ``"patched"`` (edits, undo and redo) and ``"deleted"`` (annotations None), on the thread
    that made the change; they must return quickly.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self._locks: dict[str, threading.Lock] = {}
        self._extract_locks: dict[str, threading.Lock] = {}
        self._locks_guard = threading.Lock()
        self._listeners: list[Listener] = []
        self._frames_cache: dict[str, int] = {}
        self._meta_cache: dict[str, dict] = {}

    # -- paths and locks ---------------------------------------------------------------------
    def path(self, session_id: str) -> Path:
        """Folder of session ``session_id`` (validated; it may not exist)."""
        return self.root / validate_id(session_id)

    def bundle_path(self, session_id: str) -> Path:
        """The session's bundle folder. Raises :class:`SessionNotFound` when the session does not exist."""
        return self._existing(session_id) / BUNDLE

    def cache_dir(self, session_id: str) -> Path:
        """The session's pipeline cache folder (``<id>/cache``; may not exist yet)."""
        return self._existing(session_id) / CACHE

    def exists(self, session_id: str) -> bool:
        return (self.path(session_id) / ANNOTATIONS).is_file()

    def _existing(self, session_id: str) -> Path:
        p = self.path(session_id)
        if not (p / ANNOTATIONS).is_file():
            raise SessionNotFound(f"no session {session_id!r}; list them with GET /api/sessions")
        return p

    def _thread_lock(self, session_id: str, table: dict | None = None) -> threading.Lock:
        with self._locks_guard:
            return (self._locks if table is None else table).setdefault(session_id, threading.Lock())

    @contextmanager
    def _locked(self, session_id: str) -> Iterator[Path]:
        p = self._existing(session_id)
        with self._thread_lock(session_id):
            with open(p / ".lock", "a+") as lf:
                fcntl.flock(lf.fileno(), fcntl.LOCK_EX)
                try:
                    yield p
                finally:
                    fcntl.flock(lf.fileno(), fcntl.LOCK_UN)

    def subscribe(self, fn: Listener) -> Callable[[], None]:
        """Call ``fn(event, id, annotations)`` after each change; returns a function that unsubscribes."""
        self._listeners.append(fn)
        return lambda: self._listeners.remove(fn) if fn in self._listeners else None

    def _notify(self, event: str, session_id: str, ann: dict | None) -> None:
        for fn in list(self._listeners):
            try:
                fn(event, session_id, copy.deepcopy(ann))
            except Exception as e:  # a broken view must not break the store
                print(f"session listener failed on {event} {session_id}: {e!r}")

    # -- reading -----------------------------------------------------------------------------
    def ids(self) -> list[str]:
        """Ids of every complete session, sorted."""
        out = []
        for p in self.root.iterdir():
            if p.is_dir() and ID_RE.match(p.name) and (p / ANNOTATIONS).is_file():
                out.append(p.name)
        return sorted(out)

    def _meta(self, session_id: str) -> dict:
        if session_id not in self._meta_cache:
            try:
                self._meta_cache[session_id] = json.loads((self.root / session_id / BUNDLE / "meta.json").read_text())
            except (OSError, ValueError):
                return {}
        return self._meta_cache[session_id]

    def info(self, session_id: str) -> SessionInfo:
        """Facts about one session (reads ``meta.json`` and ``annotations.json`` only, no frames)."""
        p = self._existing(session_id)
        ann = self.annotations(session_id)
        meta = self._meta(session_id)
        frames = self._n_frames(session_id)
        return SessionInfo(
            id=session_id, path=p, frames=frames if frames is not None else 0,
            fps=float(meta.get("fps", 0.0)), width=int(meta.get("width", 0)), height=int(meta.get("height", 0)),
            task=meta.get("task"), object_prompt=meta.get("object_prompt"),
            ground_truth=(p / BUNDLE / "ground_truth.json").is_file(), version=int(ann.get("version", 0)),
            modified=(p / ANNOTATIONS).stat().st_mtime,
        )

    def list(self) -> builtins.list[SessionInfo]:   # builtins: the method's name shadows the type here
        """Every session's :class:`SessionInfo`, sorted by id."""
        out = []
        for sid in self.ids():
            try:
                out.append(self.info(sid))
            except SessionNotFound:  # deleted meanwhile
                pass
        return out

    def get(self, session_id: str) -> dict[str, Any]:
        """One session as JSON: its info plus ``annotations`` and the undo/redo labels."""
        d = self.info(session_id).to_json()
        d["annotations"] = self.annotations(session_id)
        d["history"] = self.history(session_id)
        return d

    def _read_annotations(self, session_id: str) -> tuple[dict[str, Any], bool]:
        """The stored annotations in the current form (:func:`studio.annotations.migrate`), and whether the
        file holds an earlier form."""
        p = self._existing(session_id)
        try:
            raw = json.loads((p / ANNOTATIONS).read_text())
        except ValueError as e:
            raise SessionError(f"session {session_id!r}: annotations.json is corrupt ({e}); delete the session "
                               "or restore the file") from None
        if not isinstance(raw, dict):
            raise SessionError(f"session {session_id!r}: annotations.json is not a JSON object; delete the session "
                               "or restore the file")
        ann = migrate(raw)
        return ann, ann != raw

    def annotations(self, session_id: str) -> dict[str, Any]:
        """The session's current annotations (a copy), in the current form: a file written by an earlier
        version is migrated (:func:`studio.annotations.migrate`) and rewritten once, its version kept."""
        ann, old = self._read_annotations(session_id)
        if old:
            with self._locked(session_id) as p:
                ann, old = self._read_annotations(session_id)   # a writer may have been first
                if old:
                    write_json_atomic(p / ANNOTATIONS, ann)
        return ann

    def open_bundle(self, session_id: str):
        """The session's :class:`studio.io.Bundle` (as stored: without the camera override)."""
        from studio.io import open_bundle

        return open_bundle(self.bundle_path(session_id))

    def _n_frames(self, session_id: str) -> int | None:
        if session_id not in self._frames_cache:
            b = self.root / session_id / BUNDLE
            n = None
            for sub in ("color", "depth"):
                if (b / sub).is_dir():
                    n = sum(1 for f in (b / sub).iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg"))
                    break
            if n is None and (b / "color.mp4").is_file():
                import cv2

                cap = cv2.VideoCapture(str(b / "color.mp4"))
                n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else None
                cap.release()
            if n is None:
                return None
            self._frames_cache[session_id] = n
        return self._frames_cache[session_id]

    # -- history -----------------------------------------------------------------------------
    def _read_history(self, p: Path) -> dict:
        try:
            h = json.loads((p / HISTORY).read_text())
            if isinstance(h, dict) and isinstance(h.get("undo"), list) and isinstance(h.get("redo"), list):
                return h
        except (OSError, ValueError):
            pass
        return {"undo": [], "redo": []}

    def history(self, session_id: str) -> dict[str, builtins.list[str]]:
        """Labels of the steps undo and redo would take, oldest first: ``{"undo": [...], "redo": [...]}``."""
        h = self._read_history(self._existing(session_id))
        return {"undo": [e.get("label") or "edit" for e in h["undo"]],
                "redo": [e.get("label") or "edit" for e in h["redo"]]}

    # -- writing -----------------------------------------------------------------------------
    def _validate(self, session_id: str, fields: Any) -> dict[str, Any]:
        meta = self._meta(session_id)
        size = (int(meta["width"]), int(meta["height"])) if "width" in meta and "height" in meta else None
        return check_edit(fields, self._n_frames(session_id), size)

    _apply = staticmethod(apply_edit)

    def patch(self, session_id: str, fields: dict[str, Any], base_version: int | None = None,
              label: str | None = None, coalesce: str | None = None) -> dict[str, Any]:
        """Merge ``fields`` into the annotations, bump ``version``, write atomically; return the new annotations.

        Top-level fields are replaced (``"grasp": null`` clears the grasp, ``"contact_windows": null`` goes
        back to the detected windows); the object-valued fields ``settings`` and ``box_overrides`` are merged
        as an RFC 7386 merge patch (``null`` deletes a key). ``settings`` must stay a valid (partial)
        :class:`studio.settings.Settings`. With ``base_version``, raises :class:`VersionConflict` if the
        annotations moved on meanwhile. The edit becomes one undo step named ``label``; with ``coalesce``,
        an edit following one with the same key within :data:`COALESCE_S` s joins that step.
        """
        clean = self._validate(session_id, fields)
        with self._locked(session_id) as p:
            ann = self._read_annotations(session_id)[0]
            if base_version is not None and int(base_version) != ann.get("version"):
                raise VersionConflict(
                    f"session {session_id!r}: annotations are at version {ann.get('version')}, the edit was based on "
                    f"{base_version}; reload and apply the edit again"
                )
            new = self._apply(ann, clean)
            new["version"] = int(ann.get("version", 0)) + 1
            hist = self._read_history(p)
            now = time.time()
            top = hist["undo"][-1] if hist["undo"] else None
            if (coalesce and top is not None and not hist["redo"] and top.get("coalesce") == coalesce
                    and now - float(top.get("time", 0)) < COALESCE_S and top.get("version") == ann.get("version")):
                for k in clean:
                    top["before"].setdefault(k, copy.deepcopy(ann.get(k)))
                    top["after"][k] = copy.deepcopy(new.get(k))
                top["time"], top["version"] = now, new["version"]
            else:
                hist["undo"].append({"label": label or ", ".join(sorted(clean)) or "edit", "coalesce": coalesce,
                                     "time": now, "version": new["version"],
                                     "before": {k: copy.deepcopy(ann.get(k)) for k in clean},
                                     "after": {k: copy.deepcopy(new.get(k)) for k in clean}})
                hist["undo"] = hist["undo"][-HISTORY_MAX:]
                hist["redo"] = []
            write_json_atomic(p / HISTORY, hist)
            write_json_atomic(p / ANNOTATIONS, new)
        self._notify("patched", session_id, new)
        return new

    def _step(self, session_id: str, undo: bool) -> dict[str, Any]:
        src, dst, side = ("undo", "redo", "before") if undo else ("redo", "undo", "after")
        with self._locked(session_id) as p:
            hist = self._read_history(p)
            if not hist[src]:
                raise NothingToUndo(f"session {session_id!r}: nothing to {src}")
            entry = hist[src].pop()
            ann = self._read_annotations(session_id)[0]
            new = copy.deepcopy(ann)
            for k, v in entry[side].items():
                new[k] = copy.deepcopy(v)
            new["version"] = int(ann.get("version", 0)) + 1
            entry["version"], entry["coalesce"] = new["version"], None
            hist[dst].append(entry)
            write_json_atomic(p / HISTORY, hist)
            write_json_atomic(p / ANNOTATIONS, new)
        self._notify("patched", session_id, new)
        return new

    def undo(self, session_id: str) -> dict[str, Any]:
        """Take back the newest edit (as a new version); raises :class:`NothingToUndo` when there is none."""
        return self._step(session_id, undo=True)

    def redo(self, session_id: str) -> dict[str, Any]:
        """Apply again the newest undone edit; raises :class:`NothingToUndo` when there is none."""
        return self._step(session_id, undo=False)

    # -- creating ----------------------------------------------------------------------------
    def _new_tmp(self, session_id: str) -> Path:
        validate_id(session_id)
        if (self.root / session_id).exists():
            raise SessionExists(f"session {session_id!r} exists already; delete it first or choose another id")
        return Path(tempfile.mkdtemp(prefix=f".new-{session_id}-", dir=self.root))

    def _finish(self, session_id: str, tmp: Path) -> dict[str, Any]:
        from studio.io import open_bundle

        try:
            open_bundle(tmp / BUNDLE).close()
            ann = default_annotations()
            write_json_atomic(tmp / ANNOTATIONS, ann)
            write_json_atomic(tmp / HISTORY, {"undo": [], "redo": []})
            try:
                os.rename(tmp, self.root / session_id)  # fails if the id was taken meanwhile
            except OSError:
                raise SessionExists(f"session {session_id!r} exists already; delete it first or choose another id") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._frames_cache.pop(session_id, None)
        self._meta_cache.pop(session_id, None)
        self._notify("created", session_id, ann)
        return ann

    def create_from_bundle_folder(self, session_id: str, src: str | os.PathLike) -> SessionInfo:
        """Copy the bundle folder ``src`` into a new session ``session_id``.

        The bundle is validated first (:class:`studio.errors.BundleError` lists its problems); the session
        appears only once complete.
        """
        from studio.io import open_bundle

        open_bundle(src).close()  # validate before copying anything
        tmp = self._new_tmp(session_id)
        try:
            shutil.copytree(src, tmp / BUNDLE)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._finish(session_id, tmp)
        self._fill_frames(session_id)
        return self.info(session_id)

    def create_generated(self, session_id: str, task: str, seed: int = 0, frames: int = 150,
                         width: int = 640, height: int = 480, on_frame: Callable | None = None) -> SessionInfo:
        """Render a synthetic demonstration of ``task`` (see :func:`studio.synth.generate`) into a new session."""
        from studio.synth import generate

        tmp = self._new_tmp(session_id)
        try:
            generate(task, tmp / BUNDLE, seed=seed, frames=frames, width=width, height=height, on_frame=on_frame)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._finish(session_id, tmp)
        self._fill_frames(session_id)
        return self.info(session_id)

    def free_id(self, filename: str) -> str:
        """A session id made from an upload's file name that no session uses yet (``name``, ``name-2``, ...)."""
        base = _id_from_filename(filename)
        if not ID_RE.match(base):
            base = "upload-" + base
        base = base[:56]
        sid, k = base, 2
        while (self.root / sid).exists():
            sid, k = f"{base}-{k}", k + 1
        return sid

    def create_from_upload(self, fileobj: BinaryIO, filename: str, session_id: str | None = None,
                           limits: UploadLimits = UploadLimits(), object_prompt: str | None = None,
                           color_topic: str | None = None, depth_topic: str | None = None) -> SessionInfo:
        """A new session from an uploaded zipped bundle, ROS 1 bag (``.bag``) or MCAP file (``.mcap``).

        ``fileobj`` is read from its start (at most ``limits.max_upload_bytes``). A zip is unpacked with
        :func:`safe_unzip` into a temp folder inside the store, the bundle in it (at the top or in a single
        folder; a zipped ROS 2 bag folder is imported) validated with :func:`studio.io.open_bundle`, then
        renamed into place: a failure leaves nothing behind. ``session_id`` None: made from ``filename``.
        Raises :class:`UploadError` / :class:`UploadTooLarge`, :class:`studio.errors.BundleError`,
        :class:`studio.errors.RecordingError`, :class:`SessionExists`.
        """
        sid = validate_id(session_id) if session_id else self.free_id(filename)
        suffix = Path(filename or "").suffix.lower()
        fileobj.seek(0)
        head = fileobj.read(8)
        fileobj.seek(0)
        is_zip = head.startswith(b"PK\x03\x04") or head.startswith(b"PK\x05\x06")
        if suffix == ".zip" and not is_zip:
            raise UploadError(f"{filename}: is not a zip archive (bad header); zip the bundle folder again")
        if not is_zip and suffix not in RECORDING_SUFFIXES:
            raise UploadError(f"{filename or 'the upload'}: not a zipped bundle, .bag or .mcap file; upload one of those")
        tmp = self._new_tmp(sid)
        try:
            if is_zip:
                unpacked = tmp / "unpacked"
                safe_unzip(fileobj, unpacked, limits)
                root = _find_bundle_root(unpacked)
                if (root / "meta.json").is_file():
                    os.rename(root, tmp / BUNDLE)
                else:  # a zipped ROS 2 bag folder
                    self._import(root, tmp, object_prompt, color_topic, depth_topic)
                shutil.rmtree(unpacked, ignore_errors=True)
            else:
                rec = tmp / f"upload{suffix}"
                copied = 0
                with open(rec, "xb") as out:
                    while chunk := fileobj.read(1 << 20):
                        copied += len(chunk)
                        if copied > limits.max_upload_bytes:
                            raise UploadTooLarge(f"the upload is larger than the limit {limits.max_upload_bytes} bytes")
                        out.write(chunk)
                self._import(rec, tmp, object_prompt, color_topic, depth_topic)
                rec.unlink()
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._finish(sid, tmp)
        self._fill_frames(sid)
        return self.info(sid)

    def _fill_frames(self, session_id: str) -> None:
        """Decode the new session's frames into the decoded-frame cache in the background (ingest), so that
        its first extraction reads no PNG; the threads stop at interpreter exit
        (:func:`studio.io.bundle.stop_frame_fills`)."""
        from studio.io.bundle import fill_frame_cache_background

        try:
            fill_frame_cache_background(self.bundle_path(session_id))
        except Exception:   # noqa: BLE001 - the cache is an optimisation: the session is there regardless
            pass

    @staticmethod
    def _import(recording: Path, tmp: Path, object_prompt, color_topic, depth_topic) -> None:
        from studio.io.recordings import import_recording

        kw = {"object_prompt": object_prompt} if object_prompt else {}
        import_recording(recording, tmp / BUNDLE, color_topic=color_topic or None, depth_topic=depth_topic or None,
                         **kw)

    def delete(self, session_id: str) -> None:
        """Remove the session folder (it disappears at once: renamed away, then deleted)."""
        p = self._existing(session_id)
        with self._thread_lock(session_id):
            trash = self.root / f".trash-{session_id}-{time.time_ns()}"
            os.rename(p, trash)
            shutil.rmtree(trash, ignore_errors=True)
        self._frames_cache.pop(session_id, None)
        self._meta_cache.pop(session_id, None)
        self._notify("deleted", session_id, None)

    # -- extraction --------------------------------------------------------------------------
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
