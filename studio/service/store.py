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

import copy
import time
from typing import Any

from studio.annotations import apply_edit, check_edit
from studio.io.atomic import write_json_atomic
from studio.service.ids import NothingToUndo, VersionConflict
from studio.service.extraction import ExtractionRun, SessionExtraction  # noqa: F401 - re-exported
from studio.service.folders import (ANNOTATIONS, BUNDLE, CACHE, COALESCE_S, EXTRACTION, HISTORY,  # noqa: F401
                                    HISTORY_MAX, Listener, SessionInfo)
from studio.service.ingest import SessionIngest


class SessionStore(SessionIngest, SessionExtraction):
    """Sessions under ``root``. Thread-safe; several processes may share ``root`` (writers use a file lock).

    Listeners registered with :meth:`subscribe` are called as ``fn(event, session_id, annotations)`` after
    ``"created"``, ``"patched"`` (edits, undo and redo) and ``"deleted"`` (annotations None), on the thread
    that made the change; they must return quickly. Reading: :class:`~studio.service.folders.SessionFolders`;
    ingest: :class:`~studio.service.ingest.SessionIngest`; extraction:
    :class:`~studio.service.extraction.SessionExtraction`; the edits and their history are here.
    """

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
