"""Writing a bundle atomically (:class:`BundleWriter`: a hidden sibling folder renamed into place when
complete) and, at ingest, its decoded-frame cache from the frames as given (:class:`_RawFrames`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import BundleError

from studio.io.bundle.frame_cache import _evict, frame_cache_budget, frame_cache_dir
from studio.io.bundle.meta import BundleMeta
from studio.io.bundle.validation import open_bundle


class _RawFrames:
    """The decoded-frame cache of a bundle being written, from the frames as given (PNG is lossless): each
    frame appended raw to a temporary ``.npy`` in the cache folder (its header written at the end), named
    by the bundle's :meth:`Bundle.frames_key` once the bundle is in place. Best effort: any problem just
    drops it (the cache is then filled by decoding, as for any bundle)."""

    HEADER = 128        # bytes reserved for the .npy header (numpy pads it to a multiple of 64)

    def __init__(self, folder: Path, meta: BundleMeta):
        self.folder, self.meta = folder, meta
        self.frame_bytes = meta.width * meta.height * 3
        self.files: dict[str, tuple[Path, Any]] = {}
        self.depth: bool | None = None
        self.count = 0
        self.ok = True
        tag = f"{os.getpid()}.{threading.get_ident()}.{id(self)}"
        for kind in ("color", "depth"):
            tmp = folder / f".ingest.{tag}.{kind}.npy.tmp"
            f = open(tmp, "wb")
            f.write(b"\0" * self.HEADER)
            self.files[kind] = (tmp, f)

    def add(self, rgb: np.ndarray, depth: np.ndarray | None) -> None:
        if not self.ok:
            return
        has = depth is not None
        if self.depth is None:
            self.depth = has
        need = (self.count + 1) * (self.frame_bytes + (self.frame_bytes * 2 // 3 if self.depth else 0))
        if has != self.depth or need > frame_cache_budget():
            self.abort()
            return
        try:
            self.files["color"][1].write(memoryview(np.ascontiguousarray(rgb)).cast("B"))
            if has:
                self.files["depth"][1].write(memoryview(np.ascontiguousarray(depth)).cast("B"))
        except OSError:
            self.abort()
            return
        self.count += 1

    def finish(self, path: Path) -> bool:
        """Name the cache after the bundle now at ``path`` and make it the bundle's; False when dropped."""
        if not self.ok or not self.count:
            self.abort()
            return False
        try:
            b = open_bundle(path)
            pc, pd = b._frame_cache_paths(self.folder)
            if len(b) != self.count or (pd is not None) != bool(self.depth):
                raise ValueError("frames differ")
            n, h, w = self.count, self.meta.height, self.meta.width
            _evict(self.folder, frame_cache_budget() - b.frame_cache_bytes())
            for kind, final, shape, dtype in (("depth", pd, (n, h, w), np.uint16), ("color", pc, (n, h, w, 3), np.uint8)):
                tmp, f = self.files[kind]
                if final is None:
                    continue
                import io

                head = io.BytesIO()
                np.lib.format.write_array_header_1_0(head, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                                            "fortran_order": False, "shape": shape})
                if len(head.getvalue()) != self.HEADER:
                    raise ValueError("unexpected .npy header size")
                f.seek(0)
                f.write(head.getvalue())
                f.close()
                os.replace(tmp, final)          # depth first: a colour file means a whole cache
            b.close()
        except (OSError, ValueError, BundleError):
            self.abort()
            return False
        self.abort()        # closes and removes what is left (the unused depth file)
        return True

    def abort(self) -> None:
        self.ok = False
        for tmp, f in self.files.values():
            try:
                f.close()
            except OSError:
                pass
            tmp.unlink(missing_ok=True)


class BundleWriter:
    """Writes a bundle atomically: frames go to a hidden sibling folder that is renamed at :meth:`close`.

    A crash before ``close`` leaves no half-written bundle at ``path``; an existing bundle there is
    replaced only when the new one is complete. ``frame_cache``: also write the bundle's decoded-frame
    cache (module docstring) from the frames as given, so that no one decodes its PNGs (ingest:
    ``studio synth``, ``studio import``); not for JPEG colour (lossy: the cache must hold what decoding gives).
    """

    def __init__(self, path: str | os.PathLike, meta: BundleMeta, jpeg: bool = False, frame_cache: bool = False):
        self.path = Path(path)
        self.meta = meta
        self.jpeg = jpeg
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        (self._tmp / "color").mkdir()
        (self._tmp / "depth").mkdir()
        self.count = 0
        self._raw: _RawFrames | None = None
        folder = frame_cache_dir() if frame_cache and not jpeg else None
        if folder is not None:
            try:
                folder.mkdir(parents=True, exist_ok=True)
                if shutil.disk_usage(folder).free > (2 << 30):
                    self._raw = _RawFrames(folder, meta)
            except OSError:
                self._raw = None

    def add(self, color_rgb: np.ndarray, depth: np.ndarray | None) -> int:
        """Append one frame. ``color_rgb``: uint8 (H, W, 3); ``depth``: uint16 (H, W) in depth units or None."""
        h, w = self.meta.height, self.meta.width
        if color_rgb.shape != (h, w, 3) or color_rgb.dtype != np.uint8:
            raise BundleError(f"frame {self.count}: colour must be uint8 {h}x{w}x3, got {color_rgb.dtype} {color_rgb.shape}")
        name = f"{self.count:06d}"
        bgr = cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR)
        if self.jpeg:
            cv2.imwrite(str(self._tmp / "color" / f"{name}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 92])
        else:
            cv2.imwrite(str(self._tmp / "color" / f"{name}.png"), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if depth is not None:
            if depth.shape != (h, w) or depth.dtype != np.uint16:
                raise BundleError(f"frame {self.count}: depth must be uint16 {h}x{w}, got {depth.dtype} {depth.shape}")
            cv2.imwrite(str(self._tmp / "depth" / f"{name}.png"), depth, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if self._raw is not None:
            self._raw.add(color_rgb, depth)
        self.count += 1
        return self.count - 1

    def close(self, ground_truth: dict | None = None) -> Path:
        """Write meta.json (and ground_truth.json), then move the bundle into place. Returns its path."""
        if not any((self._tmp / "depth").iterdir()):
            (self._tmp / "depth").rmdir()
        (self._tmp / "meta.json").write_text(json.dumps(self.meta.to_json(), indent=2))
        if ground_truth is not None:
            (self._tmp / "ground_truth.json").write_text(json.dumps(ground_truth))
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            self.path.rename(old)
            self._tmp.rename(self.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            self._tmp.rename(self.path)
        if self._raw is not None:
            self._raw.finish(self.path)
            self._raw = None
        return self.path

    def abort(self) -> None:
        """Drop everything written so far."""
        shutil.rmtree(self._tmp, ignore_errors=True)
        if self._raw is not None:
            self._raw.abort()
            self._raw = None

    def __enter__(self) -> "BundleWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
