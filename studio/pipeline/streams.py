"""Partial results streamed between the two processes of an extraction while the stages still run.

- :class:`_LazyBoxes`: the hand boxes of a :class:`studio.perception.hands.HandStream` as the object tracker
  reads them (``boxes[k]`` detects the hands up to frame ``k`` first; the worker prepares frames from the
  end backwards).
- :func:`_tags_in_worker` (in the worker) and :class:`_TagStream` (here): the worker writes each
  ``_TAG_CHUNK`` frames' tags to one file in a fresh folder under /dev/shm as it finds them; the object
  detector here reads them as they come. The tags' final poses are made by whichever process claims a chunk
  first (an ``O_EXCL`` claim file): the worker from the last chunk backwards once it has found them all, this
  process from the first forwards. The poses are the same whoever makes them. A worker that fails or dies
  raises :class:`_TagsFailed` here, and the tag stage then runs in this process.
"""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path
from concurrent.futures import Future
from typing import Any, Callable

import numpy as np

from studio.pipeline.extraction import _box_list
from studio.pipeline.tags import _tag_detections, _tag_dicts, _tag_settings
from studio.settings import PerceptionSettings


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
        self.n, self.poser, self.on_frame = n, poser, on_frame
        self.fut: Future = Future()     # the worker's task (set by the caller once submitted)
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
