"""The session store: one folder per demonstration, holding the bundle and the user's annotations.

Layout::

    <root>/<id>/bundle/            the demonstration bundle (see :mod:`studio.io.bundle`)
    <root>/<id>/annotations.json   the user's edits (below), rewritten atomically
    <root>/<id>/.lock              the file lock serialising writers across processes

``annotations.json``::

    {"version": int, "contact_windows": [[start, end], ...], "box_overrides": {}, "grasp": null,
     "robot": "panda", "settings": {}}

``contact_windows`` are inclusive frame indices. Every change goes through :meth:`SessionStore.patch`, which
holds a per-session thread lock and an ``fcntl`` file lock, so concurrent writers (threads, or the CLI and
the server) never lose one another's updates; each patch bumps ``version`` by one.

Session ids match ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$``: no dots, slashes or other path escapes.
Nothing here imports ``app``.
"""

from __future__ import annotations

import copy
import fcntl
import json
import os
import re
import shutil
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from studio.errors import StudioError

ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
ANNOTATIONS = "annotations.json"
BUNDLE = "bundle"
ROBOTS = ("panda", "ur5", "ur3", "ur10")
EDITABLE = ("contact_windows", "box_overrides", "grasp", "robot", "settings")


class SessionError(StudioError):
    """A session operation cannot be done (the message says why and what to do)."""


class InvalidSessionId(SessionError):
    """A session id is not of the form ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$``."""


class SessionNotFound(SessionError):
    """No session has this id."""


class SessionExists(SessionError):
    """A session with this id exists already."""


class AnnotationError(SessionError):
    """An annotation edit is malformed (unknown field, bad contact window, ...)."""


class VersionConflict(SessionError):
    """The annotations changed since the version the edit was based on."""


def validate_id(session_id: Any) -> str:
    """Return ``session_id`` if it is a valid id, else raise :class:`InvalidSessionId`."""
    if not isinstance(session_id, str) or not ID_RE.match(session_id):
        raise InvalidSessionId(
            f"invalid session id {session_id!r}: use 1-64 letters, digits, '-' or '_', starting with a letter or digit"
        )
    return session_id


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` atomically: temp file in the same folder, fsync, ``os.replace``.

    A crash at any point leaves either the old file or the new one, never a mix; the temp file is removed
    on failure.
    """
    path = Path(path)
    data = json.dumps(obj, indent=2).encode()  # serialise first: a bad object never touches the disk
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def default_annotations(ground_truth: dict | None = None) -> dict[str, Any]:
    """Fresh annotations. Contact windows come from the bundle's ground truth when it has one.

    (Until perception exists this is the only source of default windows; without ground truth: ``[]``.)
    """
    windows: list[list[int]] = []
    if ground_truth and isinstance(ground_truth.get("contact_windows"), list):
        windows = [[int(s), int(e)] for s, e in ground_truth["contact_windows"]]
    return {"version": 1, "contact_windows": windows, "box_overrides": {}, "grasp": None, "robot": "panda",
            "settings": {}}


def _merge_patch(target: Any, patch: Any) -> Any:
    """RFC 7386 JSON merge patch: objects merge recursively, ``null`` deletes a key, anything else replaces."""
    if not isinstance(patch, dict):
        return copy.deepcopy(patch)
    out = dict(target) if isinstance(target, dict) else {}
    for k, v in patch.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = _merge_patch(out.get(k), v)
    return out


def _check_windows(windows: Any, n_frames: int | None) -> list[list[int]]:
    if not isinstance(windows, list):
        raise AnnotationError("contact_windows must be a list of [start, end] frame pairs, e.g. [[10, 40]]")
    out = []
    for w in windows:
        if (not isinstance(w, (list, tuple)) or len(w) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) for x in w)):
            raise AnnotationError(f"contact window {w!r}: must be [start, end] with whole frame numbers")
        s, e = int(w[0]), int(w[1])
        if s < 0 or e < s:
            raise AnnotationError(f"contact window {w!r}: needs 0 <= start <= end (inclusive frame indices)")
        if n_frames is not None and e >= n_frames:
            raise AnnotationError(f"contact window {w!r}: end is past the last frame {n_frames - 1}")
        out.append([s, e])
    return sorted(out)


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


class SessionStore:
    """Sessions under ``root``. Thread-safe; several processes may share ``root`` (writers use a file lock).

    Listeners registered with :meth:`subscribe` are called as ``fn(event, session_id, annotations)`` after
    ``"created"``, ``"patched"`` and ``"deleted"`` (annotations None), on the thread that made the change;
    they must return quickly.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self._locks: dict[str, threading.Lock] = {}
        self._locks_guard = threading.Lock()
        self._listeners: list[Listener] = []
        self._frames_cache: dict[str, int] = {}

    # -- paths and locks ---------------------------------------------------------------------
    def path(self, session_id: str) -> Path:
        """Folder of session ``session_id`` (validated; it may not exist)."""
        return self.root / validate_id(session_id)

    def bundle_path(self, session_id: str) -> Path:
        """The session's bundle folder. Raises :class:`SessionNotFound` when the session does not exist."""
        return self._existing(session_id) / BUNDLE

    def exists(self, session_id: str) -> bool:
        return (self.path(session_id) / ANNOTATIONS).is_file()

    def _existing(self, session_id: str) -> Path:
        p = self.path(session_id)
        if not (p / ANNOTATIONS).is_file():
            raise SessionNotFound(f"no session {session_id!r}; list them with GET /api/sessions")
        return p

    def _thread_lock(self, session_id: str) -> threading.Lock:
        with self._locks_guard:
            return self._locks.setdefault(session_id, threading.Lock())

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

    def info(self, session_id: str) -> SessionInfo:
        """Facts about one session (reads ``meta.json`` and ``annotations.json`` only, no frames)."""
        p = self._existing(session_id)
        ann = self.annotations(session_id)
        try:
            meta = json.loads((p / BUNDLE / "meta.json").read_text())
        except (OSError, ValueError):
            meta = {}
        frames = self._n_frames(session_id)
        return SessionInfo(
            id=session_id, path=p, frames=frames if frames is not None else 0,
            fps=float(meta.get("fps", 0.0)), width=int(meta.get("width", 0)), height=int(meta.get("height", 0)),
            task=meta.get("task"), object_prompt=meta.get("object_prompt"),
            ground_truth=(p / BUNDLE / "ground_truth.json").is_file(), version=int(ann.get("version", 0)),
            modified=(p / ANNOTATIONS).stat().st_mtime,
        )

    def list(self) -> list[SessionInfo]:
        """Every session's :class:`SessionInfo`, sorted by id."""
        out = []
        for sid in self.ids():
            try:
                out.append(self.info(sid))
            except SessionNotFound:  # deleted meanwhile
                pass
        return out

    def get(self, session_id: str) -> dict[str, Any]:
        """One session as JSON: its info plus ``annotations``."""
        d = self.info(session_id).to_json()
        d["annotations"] = self.annotations(session_id)
        return d

    def annotations(self, session_id: str) -> dict[str, Any]:
        """The session's current annotations (a copy)."""
        p = self._existing(session_id)
        try:
            return json.loads((p / ANNOTATIONS).read_text())
        except ValueError as e:
            raise SessionError(f"session {session_id!r}: annotations.json is corrupt ({e}); delete the session "
                               "or restore the file") from None

    def open_bundle(self, session_id: str):
        """The session's :class:`studio.io.Bundle`."""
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

    # -- writing -----------------------------------------------------------------------------
    def patch(self, session_id: str, fields: dict[str, Any], base_version: int | None = None) -> dict[str, Any]:
        """Merge ``fields`` into the annotations, bump ``version``, write atomically; return the new annotations.

        Top-level fields are replaced (``"grasp": null`` clears the grasp); the object-valued fields
        ``settings`` and ``box_overrides`` are merged as an RFC 7386 merge patch (``null`` deletes a key).
        With ``base_version``, raises :class:`VersionConflict` if the annotations moved on meanwhile.
        """
        if not isinstance(fields, dict):
            raise AnnotationError("an annotation edit must be a JSON object such as {\"contact_windows\": [[10, 40]]}")
        unknown = sorted(set(fields) - set(EDITABLE))
        if unknown:
            raise AnnotationError(f"unknown annotation field(s) {', '.join(unknown)}; editable: {', '.join(EDITABLE)}")
        clean = dict(fields)
        if "contact_windows" in clean:
            clean["contact_windows"] = _check_windows(clean["contact_windows"], self._n_frames(session_id))
        if "robot" in clean and clean["robot"] not in ROBOTS:
            raise AnnotationError(f"robot {clean['robot']!r} is not known; choose one of {', '.join(ROBOTS)}")
        for key in ("settings", "box_overrides"):
            if key in clean and not isinstance(clean[key], dict):
                raise AnnotationError(f"{key} must be a JSON object")
        if "grasp" in clean and clean["grasp"] is not None and not isinstance(clean["grasp"], dict):
            raise AnnotationError("grasp must be a JSON object or null")
        with self._locked(session_id) as p:
            ann = self.annotations(session_id)
            if base_version is not None and int(base_version) != ann.get("version"):
                raise VersionConflict(
                    f"session {session_id!r}: annotations are at version {ann.get('version')}, the edit was based on "
                    f"{base_version}; reload and apply the edit again"
                )
            for k, v in clean.items():
                if k in ("settings", "box_overrides"):
                    ann[k] = _merge_patch(ann.get(k, {}), v)
                else:
                    ann[k] = copy.deepcopy(v)
            ann["version"] = int(ann.get("version", 0)) + 1
            write_json_atomic(p / ANNOTATIONS, ann)
        self._notify("patched", session_id, ann)
        return ann

    def _new_tmp(self, session_id: str) -> Path:
        validate_id(session_id)
        if (self.root / session_id).exists():
            raise SessionExists(f"session {session_id!r} exists already; delete it first or choose another id")
        return Path(tempfile.mkdtemp(prefix=f".new-{session_id}-", dir=self.root))

    def _finish(self, session_id: str, tmp: Path) -> dict[str, Any]:
        from studio.io import open_bundle

        try:
            bundle = open_bundle(tmp / BUNDLE)
            ann = default_annotations(bundle.ground_truth())
            bundle.close()
            write_json_atomic(tmp / ANNOTATIONS, ann)
            try:
                os.rename(tmp, self.root / session_id)  # fails if the id was taken meanwhile
            except OSError:
                raise SessionExists(f"session {session_id!r} exists already; delete it first or choose another id") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._frames_cache.pop(session_id, None)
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
        return self.info(session_id)

    def delete(self, session_id: str) -> None:
        """Remove the session folder (it disappears at once: renamed away, then deleted)."""
        p = self._existing(session_id)
        with self._thread_lock(session_id):
            trash = self.root / f".trash-{session_id}-{time.time_ns()}"
            os.rename(p, trash)
            shutil.rmtree(trash, ignore_errors=True)
        self._frames_cache.pop(session_id, None)
        self._notify("deleted", session_id, None)
