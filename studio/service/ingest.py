"""Ingest into the session store: a new session from a bundle folder, a synthetic demonstration, an upload
(a zipped bundle or a recording); and deleting one. A session appears only once complete (made in a hidden
temporary folder, renamed into place); its frames are decoded into the decoded-frame cache in the background.
"""



from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, BinaryIO, Callable

from studio.annotations import default_annotations
from studio.io.atomic import write_json_atomic
from studio.service.ids import ID_RE, SessionExists, UploadError, UploadTooLarge, validate_id
from studio.service.uploads import RECORDING_SUFFIXES, UploadLimits, _find_bundle_root, _id_from_filename, safe_unzip
from studio.service.folders import ANNOTATIONS, BUNDLE, HISTORY, SessionFolders, SessionInfo


class SessionIngest(SessionFolders):
    """Creating and deleting sessions (:class:`studio.service.store.SessionStore`'s ingest half)."""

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
