"""The decoded-frame cache of bundles: where it lives and its budget, the fill that writes it (also in the
background at ingest), and the eviction of old entries.

:meth:`studio.io.bundle.Bundle.write_frame_cache` decodes every frame once into two raw arrays
(``<key>.color.npy`` uint8 (N, H, W, 3) RGB and ``<key>.depth.npy`` uint16 (N, H, W)) under
:func:`frame_cache_dir`; ``STUDIO_FRAME_CACHE`` = a folder, or ``off``; ``STUDIO_FRAME_CACHE_GB`` = the
budget (default 4).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from studio.errors import BundleError

if TYPE_CHECKING:
    from studio.io.bundle.reading import Bundle


FRAME_CACHE_ENV = "STUDIO_FRAME_CACHE"
FRAME_CACHE_BUDGET_ENV = "STUDIO_FRAME_CACHE_GB"
_OFF = ("", "0", "off", "no", "false", "none")


def frame_cache_dir() -> Path | None:
    """Folder of decoded-frame caches: ``$STUDIO_FRAME_CACHE``, else ``$XDG_CACHE_HOME/studio/frames``
    (``~/.cache/studio/frames``); None when ``STUDIO_FRAME_CACHE`` is ``off``/``0``."""
    v = os.environ.get(FRAME_CACHE_ENV)
    if v is not None:
        return None if v.strip().lower() in _OFF else Path(v).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "studio" / "frames"


def frame_cache_budget() -> int:
    """Bytes the frame-cache folder may hold (``STUDIO_FRAME_CACHE_GB``, default 4 GB)."""
    try:
        gb = float(os.environ.get(FRAME_CACHE_BUDGET_ENV, "4"))
    except ValueError:
        gb = 4.0
    return int(max(gb, 0.0) * 1024 ** 3)


class _FrameFill:
    """Writes a bundle's decoded-frame cache: ``start(threads)`` decoders claim frames in order, decode
    colour and depth, ``os.pwrite`` them (the GIL is released) into temporary ``.npy`` files mapped for
    reading; :meth:`get` serves a frame once written (decoding it itself when nobody has claimed it yet).
    The thread finishing the last frame renames the files into place and opens them on the bundle; any
    failure abandons the cache (the bundle then decodes on demand)."""

    def __init__(self, bundle: "Bundle", color_path: Path, depth_path: Path | None):
        self.b = bundle
        self.bundles: list[Bundle] = [bundle]     # open bundle objects served by this fill (frames of b's files)
        self.key = str(color_path)
        n, h, w = len(bundle), bundle.meta.height, bundle.meta.width
        self.n = n
        self.state = bytearray(n)      # 0 to do, 1 being decoded, 2 written
        self.done = 0
        self.cursor = 0
        self.failed = False
        self.finishing = False
        self.finished = threading.Event()
        self.cond = threading.Condition()
        self.on_demand = bundle._video is None      # a video decodes in order only (one reader)
        self.threads: list[threading.Thread] = []
        self.outs: list[dict] = []
        tag = f"{os.getpid()}.{threading.get_ident()}.{id(self)}"
        try:
            for final, shape, dtype in ((color_path, (n, h, w, 3), np.uint8), (depth_path, (n, h, w), np.uint16)):
                if final is None:
                    continue
                tmp = final.with_name(f".{final.name}.{tag}.tmp")
                self.outs.append({"final": final, "tmp": tmp, "fd": None})
                with open(tmp, "wb") as f:
                    np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                             "fortran_order": False, "shape": shape})
                    offset = f.tell()
                    f.truncate(offset + int(np.prod(shape)) * np.dtype(dtype).itemsize)
                o = self.outs[-1]
                o["fd"] = os.open(tmp, os.O_WRONLY)
                o["offset"], o["size"] = offset, int(np.prod(shape[1:])) * np.dtype(dtype).itemsize
                o["view"] = np.asarray(np.load(tmp, mmap_mode="r"))
        except BaseException:
            self._cleanup()
            raise

    def start(self, threads: int) -> None:
        workers = max(1, threads) if self.on_demand else 1
        # plain (non-daemon) threads: each ends when no frame is left to claim or the cache is abandoned
        # (stop_frame_fills, also run at interpreter exit: no decoder is left inside native code)
        self.threads = [threading.Thread(target=self._work, name=f"studio-frames-{i}", daemon=False)
                        for i in range(workers)]
        with _FILLS_LOCK:
            _FILLS[self.key] = self
        for t in self.threads:
            t.start()

    def attach(self, bundle: "Bundle") -> bool:
        """Serve ``bundle`` (another object of the same frames) too; False when this fill is over."""
        with self.cond:
            if self.failed or self.finishing or self.finished.is_set():
                return False
            self.bundles.append(bundle)
            return True

    def detach(self, bundle: "Bundle") -> None:
        """``bundle`` was closed: it no longer reads from this fill, which is cancelled when nobody does."""
        with self.cond:
            if bundle in self.bundles:
                self.bundles.remove(bundle)
            alone = not self.bundles
        if bundle._fill is self:
            bundle._fill = None
        if alone:
            self.cancel()

    def _put(self, j: int, k: int, frame: np.ndarray) -> None:
        o = self.outs[j]
        buf = np.ascontiguousarray(frame)
        if buf.nbytes != o["size"]:
            raise BundleError(f"frame {k}: decoded to {buf.shape}, not the bundle's "
                              f"{self.b.meta.height}x{self.b.meta.width}; re-export the frames at meta.json's size")
        os.pwrite(o["fd"], memoryview(buf).cast("B"), o["offset"] + k * o["size"])

    def _decode(self, k: int) -> tuple[np.ndarray, np.ndarray | None]:
        b = self.b
        rgb = b._peek(b._colors, k, b._read_color)
        self._put(0, k, rgb)
        dep = None
        if len(self.outs) > 1:
            dep = b._peek(b._depths, k, b._read_depth_raw)
            self._put(1, k, dep)
        return rgb, dep

    def _run(self, k: int, raise_errors: bool) -> tuple[np.ndarray, np.ndarray | None] | None:
        """Decode and write claimed frame ``k``; on failure abandon the cache (and re-raise if asked)."""
        try:
            out = self._decode(k)
        except BaseException:
            self._abandon()
            if raise_errors:
                raise
            return None
        with self.cond:
            self.state[k] = 2
            self.done += 1
            last = self.done == self.n
            self.cond.notify_all()
        if last:
            self._finish()
        return out

    def _work(self) -> None:
        while True:
            with self.cond:
                while self.cursor < self.n and self.state[self.cursor] != 0:
                    self.cursor += 1
                if self.failed or self.cursor >= self.n:
                    return
                k = self.cursor
                self.state[k] = 1
            if self._run(k, raise_errors=False) is None:
                return

    def get(self, k: int) -> tuple[np.ndarray, np.ndarray | None] | None:
        """Frame ``k`` (colour, depth or None), or None when the cache was abandoned."""
        with self.cond:
            mine = self.on_demand and not self.failed and self.state[k] == 0
            if mine:
                self.state[k] = 1
            else:
                while not self.failed and self.state[k] != 2:
                    self.cond.wait()
            ok = self.state[k] == 2
        if mine:
            return self._run(k, raise_errors=True)
        if not ok:
            return None
        return self.outs[0]["view"][k], (self.outs[1]["view"][k] if len(self.outs) > 1 else None)

    def join(self) -> bool:
        """Wait until every frame is written; True when the cache is open on the bundle."""
        self.finished.wait()
        return not self.failed

    def cancel(self) -> None:
        with self.cond:
            if self.finished.is_set():
                return
        self._abandon()

    def _close_fds(self) -> None:
        for o in self.outs:
            if o.get("fd") is not None:
                try:
                    os.close(o["fd"])
                except OSError:
                    pass
                o["fd"] = None

    def _cleanup(self) -> None:
        self._close_fds()
        for o in self.outs:
            try:
                o["tmp"].unlink()
            except OSError:
                pass

    def _finish(self) -> None:
        with self.cond:
            if self.failed:
                return
            self.finishing = True      # cancel() no longer applies
        # no fsync: the page cache serves readers; the kernel writes the files back
        self._close_fds()
        try:
            for o in reversed(self.outs):      # depth first: a colour file means a whole cache
                os.replace(o["tmp"], o["final"])
        except OSError:
            self.finishing = False
            self._abandon()
            return
        with self.cond:
            bundles = list(self.bundles)
        for b in bundles:
            with b._cache_lock:        # frames are read from the cache from now on (the views follow the rename)
                b._mm_color = self.outs[0]["view"]
                b._mm_depth = self.outs[1]["view"] if len(self.outs) > 1 else None
                b._frame_cache_files = (self.outs[0]["final"], self.outs[1]["final"] if len(self.outs) > 1 else None)
                b._colors.clear()
                b._depths.clear()
                if b._fill is self:
                    b._fill = None
        self._unregister()
        self.finished.set()

    def _unregister(self) -> None:
        with _FILLS_LOCK:
            if _FILLS.get(self.key) is self:
                del _FILLS[self.key]

    def _abandon(self) -> None:
        with self.cond:
            if self.failed or self.finishing or self.finished.is_set():
                return
            self.failed = True
            self.cond.notify_all()
        self._cleanup()
        with self.cond:
            bundles = list(self.bundles)
        for b in bundles:
            if b._fill is self:
                b._fill = None
        self._unregister()
        self.finished.set()


_FILLS: dict[str, _FrameFill] = {}     # decoded-frame caches being written in this process, by colour file
_FILLS_LOCK = threading.Lock()


def stop_frame_fills(timeout: float = 10.0) -> None:
    """Abandon every decoded-frame cache being written in this process and wait for its decoder threads
    (each finishes the frame it is decoding). Run at interpreter exit too (before non-daemon threads are
    joined), so no decoder is inside native code when the interpreter goes away."""
    with _FILLS_LOCK:
        fills = list(_FILLS.values())
    for f in fills:
        f.cancel()
    for f in fills:
        for t in f.threads:
            if t is not threading.current_thread():
                t.join(timeout)


if hasattr(threading, "_register_atexit"):     # CPython >= 3.9: runs before threading joins non-daemon threads
    try:
        threading._register_atexit(stop_frame_fills)
    except RuntimeError:        # interpreter already shutting down
        pass


def fill_frame_cache_background(path: str | os.PathLike, threads: int = 2) -> bool:
    """Start writing the decoded-frame cache of the bundle at ``path`` in the background (ingest: an
    uploaded, copied or generated bundle), unless it exists; returns whether decoding started. Another
    :class:`Bundle` of the same frames opened meanwhile reads from the same fill (no second decode); the
    threads end with the last frame, or at :func:`stop_frame_fills`."""
    try:
        from studio.io.bundle.validation import open_bundle

        b = open_bundle(path)
    except BundleError:
        return False
    if b.frame_cache_open:
        b.close()
        return False
    if not b.write_frame_cache(threads=threads, wait=False):      # off, over budget or no disk
        b.close()
        return False
    return True      # the fill's threads hold the bundle until the last frame is written (never closed here)


def _evict(folder: Path, keep_bytes: int) -> None:
    """Delete the least recently used decoded-frame caches in ``folder`` until at most ``keep_bytes`` remain
    (stale temporary files of crashed writers older than an hour go first)."""
    import time

    entries = []
    for p in folder.iterdir():
        try:
            st = p.stat()
        except OSError:
            continue
        if p.name.endswith(".tmp"):
            if time.time() - st.st_mtime > 3600:
                p.unlink(missing_ok=True)
            continue
        if p.name.endswith(".npy"):
            entries.append((st.st_mtime, st.st_size, p))
    groups: dict[str, list] = {}     # a bundle's colour and depth files go together
    for mtime, size, p in entries:
        g = groups.setdefault(p.name.split(".")[0], [0.0, 0, []])
        g[0], g[1] = max(g[0], mtime), g[1] + size
        g[2].append(p)
    total = sum(g[1] for g in groups.values())
    for _, size, paths in sorted(groups.values(), key=lambda g: g[0]):
        if total <= keep_bytes:
            break
        for p in paths:
            try:
                p.unlink()
            except OSError:
                pass
        total -= size
