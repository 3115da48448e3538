"""The session store's folders: paths, locks, listeners and the reading side (ids, infos, annotations,
history, the bundle). :class:`studio.service.store.SessionStore` builds the edits, ingest and extraction on
this; the layout of a session folder is described there.
"""



from __future__ import annotations

import builtins
import copy
import fcntl
import json
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from studio.annotations import migrate
from studio.errors import SessionError
from studio.io.atomic import write_json_atomic
from studio.service.ids import ID_RE, SessionNotFound, validate_id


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



Listener = Callable[[str, str, "dict | None"], None]


class SessionFolders:
    """Sessions under ``root``: where each one's files are, its locks and listeners, and reading them."""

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
