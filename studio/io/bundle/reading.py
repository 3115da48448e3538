"""Reading a bundle: :class:`Bundle` (frames load lazily; colour, raw and metric depth, depth views that
convert only what is read, the decoded-frame cache opened or written) and the bundle spec that lets the
worker process open the same bundle (:func:`bundle_spec`, :func:`bundle_from_spec`).

Frames: colour RGB uint8 (H, W, 3); depth uint16 units (``depth_raw``) or metres (``depth``), 0 / NaN = no
reading, aligned to colour; pixels [u, v].
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import BundleError

from studio.io.bundle.frame_cache import _FILLS, _FILLS_LOCK, _evict, _FrameFill, frame_cache_budget, frame_cache_dir
from studio.io.bundle.meta import BundleMeta


IMAGE_EXTS = (".png", ".jpg", ".jpeg")


_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)   # OpenCV >= 4.10 decodes straight to RGB


_FRAME_RE = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)


def _list_frames(folder: Path, problems: list[str], label: str) -> list[Path]:
    """Numbered image files in ``folder``, sorted; gaps and stray names become problems."""
    if not folder.is_dir():
        return []
    numbered: dict[int, Path] = {}
    for p in folder.iterdir():
        m = _FRAME_RE.match(p.name)
        if m:
            idx = int(m.group(1))
            if idx in numbered:
                problems.append(f"{label}/: two files for frame {idx} ({numbered[idx].name}, {p.name}); keep one")
            numbered[idx] = p
    if not numbered:
        return []
    idxs = sorted(numbered)
    expected = list(range(idxs[0], idxs[0] + len(idxs)))
    if idxs != expected or idxs[0] != 0:
        missing = sorted(set(range(0, idxs[-1] + 1)) - set(idxs))
        shown = ", ".join(f"{m:06d}" for m in missing[:5]) + (" ..." if len(missing) > 5 else "")
        problems.append(
            f"{label}/: frame numbering has gaps (missing {shown}); number frames 000000, 000001, ... without holes"
        )
    return [numbered[i] for i in idxs]


class DepthView:
    """Metric depth of one frame, converted only where it is read: ``view[y0:y1, x0:x1]`` is exactly
    ``bundle.depth(i)[y0:y1, x0:x1]`` (float32 m, NaN = no reading) at the cost of the crop. ``shape``,
    ``dtype`` and ``ndim`` are the full frame's; anything else (``np.asarray(view)``, ``view.copy()``, ...)
    converts the whole frame once."""

    __slots__ = ("raw", "scale", "_full")

    def __init__(self, raw: np.ndarray, scale: float):
        self.raw, self.scale, self._full = raw, np.float32(scale), None

    shape = property(lambda self: self.raw.shape)
    ndim = property(lambda self: self.raw.ndim)
    dtype = property(lambda self: np.dtype(np.float32))

    def _convert(self, r: np.ndarray) -> np.ndarray:
        d = r.astype(np.float32) * self.scale
        d[r == 0] = np.nan
        return d

    def full(self) -> np.ndarray:
        """The whole frame, float32 metres."""
        if self._full is None:
            self._full = self._convert(self.raw)
        return self._full

    def __getitem__(self, key) -> np.ndarray:
        r = self.raw[key]
        if np.ndim(r) == 0:
            return np.float32(np.nan) if r == 0 else np.float32(r) * self.scale
        return self._convert(np.asarray(r))

    def __array__(self, dtype=None, copy=None):
        a = self.full()
        return a if dtype is None else a.astype(dtype)

    def __getattr__(self, name: str):
        return getattr(self.full(), name)


class Bundle:
    """A loaded, validated demonstration bundle. Frames are read on demand.

    Use :func:`open_bundle` to create one. ``color(i)`` is RGB uint8 (H, W, 3); ``depth(i)`` is float32
    metres (H, W) with NaN where the sensor gave no reading.
    """

    def __init__(self, root: Path, meta: BundleMeta, color_files: list[Path] | None, video: Path | None,
                 depth_files: list[Path]):
        self.root = root
        self.meta = meta
        self._color_files = color_files
        self._video = video
        self._depth_files = depth_files
        self._cap: Any = None      # cv2.VideoCapture of color.mp4, opened on first read
        self._cap_next = 0
        self._n_video = 0
        if video is not None:
            cap = cv2.VideoCapture(str(video))
            self._n_video = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            cap.release()
        # plain dict caches (no bound-method lru_cache: that makes a reference cycle, so decoded frames
        # would wait for the cyclic garbage collector instead of being freed with the bundle)
        self.cache_size = 64
        self._colors: OrderedDict[int, np.ndarray] = OrderedDict()
        self._depths: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_lock = threading.Lock()
        self._mm_color: np.ndarray | None = None    # decoded-frame cache (memory-mapped), when open
        self._mm_depth: np.ndarray | None = None
        self._fill: _FrameFill | None = None         # a decoded-frame cache being written, when any
        self._frame_cache_files: tuple[Path, Path | None] | None = None   # the open decoded-frame cache's files

    # -- sizes -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._color_files) if self._color_files is not None else self._n_video

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self)

    @property
    def duration(self) -> float:
        """Length of the demonstration in seconds."""
        return len(self) / self.meta.fps

    @property
    def has_depth(self) -> bool:
        return bool(self._depth_files)

    @property
    def ground_truth_path(self) -> Path:
        return self.root / "ground_truth.json"

    def ground_truth(self) -> dict | None:
        """The parsed ``ground_truth.json``, or None when the bundle has none."""
        p = self.ground_truth_path
        if not p.exists():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise BundleError(f"ground_truth.json: cannot be parsed ({e}); regenerate it with 'studio synth'") from None

    # -- frames ------------------------------------------------------------------------------
    def _check_index(self, i: int) -> int:
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} is outside 0..{len(self) - 1}")
        return int(i)

    def _read_color(self, i: int) -> np.ndarray:
        if self._color_files is not None:
            path = self._color_files[i]
            img = cv2.imread(str(path), _IMREAD_RGB if _IMREAD_RGB is not None else cv2.IMREAD_COLOR)
            if img is None:
                raise BundleError(f"{path.relative_to(self.root)}: cannot be read (truncated or not an image); replace it")
            return img if _IMREAD_RGB is not None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if self._cap is None or i != self._cap_next:
            if self._cap is None:
                self._cap = cv2.VideoCapture(str(self._video))
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        self._cap_next = i + 1
        if not ok:
            raise BundleError(f"color.mp4: frame {i} cannot be decoded; re-encode the video")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _cached(self, store: OrderedDict, i: int, read) -> np.ndarray:
        with self._cache_lock:
            if i in store:
                store.move_to_end(i)
                return store[i]
        value = read(i)
        with self._cache_lock:
            store[i] = value
            while len(store) > self.cache_size:
                store.popitem(last=False)
        return value

    def _peek(self, store: OrderedDict, i: int, read) -> np.ndarray:
        """Frame ``i`` from ``store`` when decoded already, else decoded now without filling the store."""
        with self._cache_lock:
            v = store.get(i)
        return read(i) if v is None else v

    def color(self, i: int) -> np.ndarray:
        """RGB frame ``i`` as uint8 (H, W, 3)."""
        mm = self._mm_color
        if mm is not None:
            return mm[self._check_index(i)]
        fill = self._fill
        if fill is not None and (got := fill.get(self._check_index(i))) is not None:
            return got[0]
        return self._cached(self._colors, self._check_index(i), self._read_color)

    def _read_depth_raw(self, i: int) -> np.ndarray:
        path = self._depth_files[i]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise BundleError(f"{path.relative_to(self.root)}: cannot be read (truncated or not an image); replace it")
        if img.dtype != np.uint16 or img.ndim != 2:
            raise BundleError(f"{path.relative_to(self.root)}: depth must be single-channel uint16, got {img.dtype} x{img.shape[2] if img.ndim == 3 else 1}")
        return img

    def depth_raw(self, i: int) -> np.ndarray | None:
        """Depth frame ``i`` as stored (uint16 units, 0 = no reading), or None without depth."""
        if not self._depth_files:
            return None
        mm = self._mm_depth
        if mm is not None:
            return mm[self._check_index(i)]
        fill = self._fill
        if fill is not None and (got := fill.get(self._check_index(i))) is not None:
            return got[1]
        return self._cached(self._depths, self._check_index(i), self._read_depth_raw)

    def depth(self, i: int) -> np.ndarray | None:
        """Depth frame ``i`` in metres, float32 (H, W), NaN = no reading; None when the bundle has no depth."""
        raw = self.depth_raw(i)
        if raw is None:
            return None
        d = raw.astype(np.float32) * np.float32(self.meta.depth_scale)
        d[raw == 0] = np.nan
        return d

    def depth_view(self, i: int) -> "DepthView | None":
        """Depth frame ``i`` in metres as a :class:`DepthView` (converted where it is read), or None."""
        raw = self.depth_raw(i)
        return None if raw is None else DepthView(raw, self.meta.depth_scale)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        if self._fill is not None:
            self._fill.detach(self)      # cancelled when no other open bundle of the same frames reads it
        self._mm_color = self._mm_depth = None
        self._frame_cache_files = None

    # -- decoded-frame cache (module docstring) ------------------------------------------------
    def frames_key(self) -> str:
        """Hash of what the decoded frames depend on: the resolved folder, the frame size and count, and
        every colour/depth file's (or the video's) name, size and modification time (ns)."""
        h = hashlib.sha256()
        h.update(f"{self.root.resolve()}|{self.meta.width}x{self.meta.height}|{len(self)}".encode())
        files = list(self._color_files or []) + ([self._video] if self._video is not None else []) \
            + list(self._depth_files or [])
        for p in files:
            st = p.stat()
            h.update(f"{p.parent.name}/{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        return h.hexdigest()[:24]

    def _frame_cache_paths(self, folder: Path) -> tuple[Path, Path | None]:
        key = self.frames_key()
        return folder / f"{key}.color.npy", (folder / f"{key}.depth.npy") if self.has_depth else None

    def frame_cache_bytes(self) -> int:
        """Size of this bundle's decoded-frame cache (bytes)."""
        px = len(self) * self.meta.width * self.meta.height
        return px * 3 + (px * 2 if self.has_depth else 0)

    @property
    def frame_cache_open(self) -> bool:
        """True when frames are read from the decoded-frame cache."""
        return self._mm_color is not None

    def open_frame_cache(self, folder: str | os.PathLike | None = None) -> bool:
        """Read frames from this bundle's decoded-frame cache in ``folder`` (default :func:`frame_cache_dir`)
        when it exists and matches the bundle; returns whether it is open."""
        if self._mm_color is not None:
            return True
        folder = frame_cache_dir() if folder is None else Path(folder)
        if folder is None or len(self) == 0:
            return False
        try:
            pc, pd = self._frame_cache_paths(folder)
            if not pc.exists() or (pd is not None and not pd.exists()):
                return False
            n, h, w = len(self), self.meta.height, self.meta.width
            mc = np.load(pc, mmap_mode="c")
            md = np.load(pd, mmap_mode="c") if pd is not None else None
            if mc.shape != (n, h, w, 3) or mc.dtype != np.uint8 or \
                    (md is not None and (md.shape != (n, h, w) or md.dtype != np.uint16)):
                return False
            for p in (pc, pd):      # recently used: kept longest by the budget
                if p is not None:
                    os.utime(p)
        except (OSError, ValueError):   # unreadable or truncated: rebuilt by write_frame_cache
            return False
        self._mm_color, self._mm_depth = np.asarray(mc), (None if md is None else np.asarray(md))
        self._frame_cache_files = (pc, pd)
        return True

    def write_frame_cache(self, folder: str | os.PathLike | None = None, threads: int = 2, wait: bool = True) -> bool:
        """Decode every frame (``threads`` decoders; cv2 releases the GIL) into this bundle's decoded-frame
        cache in ``folder`` (default :func:`frame_cache_dir`) and open it.

        Written to temporary files renamed when complete (a concurrent reader sees the whole cache or none).
        With ``wait`` False the decoding goes on in the background and frames asked for meanwhile are
        served as soon as they are decoded (one nobody is decoding yet is decoded by the asker), so the
        detectors can start at once. Returns False, and changes nothing, when the cache is off, would not
        fit the budget or the disk, or cannot be written (frames are then decoded on demand as before)."""
        if self.open_frame_cache(folder):
            return True
        if self._fill is not None:
            return self._fill.join() if wait else True
        folder = frame_cache_dir() if folder is None else Path(folder)
        need = self.frame_cache_bytes()
        if folder is None or len(self) == 0 or need > frame_cache_budget():
            return False
        try:
            paths = self._frame_cache_paths(folder)
            with _FILLS_LOCK:
                other = _FILLS.get(str(paths[0]))
                if other is not None and other.attach(self):   # another bundle object of these frames fills it
                    self._fill = other
            if other is not None:
                if self._fill is other:
                    return other.join() if wait else True
                other.finished.wait(60.0)      # it is finishing (its files about to be in place) or gave up
            if self.open_frame_cache(folder):      # a fill unregisters after its files are in place
                return True
            folder.mkdir(parents=True, exist_ok=True)
            if shutil.disk_usage(folder).free < need + (1 << 30):
                return False
            _evict(folder, frame_cache_budget() - need)
            fill = _FrameFill(self, *paths)
        except (OSError, ValueError):
            return False
        self._fill = fill
        fill.start(threads)
        return fill.join() if wait else True

    def summary(self, sample: int = 10) -> dict[str, Any]:
        """Facts for ``studio info``: frames, size, fps, duration, depth coverage, camera position."""
        n = len(self)
        cover = None
        if self.has_depth and n:
            idx = np.unique(np.linspace(0, n - 1, min(sample, n)).astype(int))
            cover = float(np.mean([np.count_nonzero(self.depth_raw(int(i))) / self.depth_raw(int(i)).size for i in idx]))
        T = self.meta.T_world_camera
        view = T[:3, 2]
        return {
            "path": str(self.root),
            "frames": n,
            "width": self.meta.width,
            "height": self.meta.height,
            "fps": self.meta.fps,
            "duration_s": round(n / self.meta.fps, 3),
            "color": "color.mp4" if self._video is not None else "color/",
            "depth": "depth/" if self.has_depth else None,
            "depth_coverage": None if cover is None else round(cover, 4),
            "camera_position_m": np.round(T[:3, 3], 4).tolist(),
            "camera_pitch_deg": round(float(np.degrees(np.arcsin(-view[2]))), 2),
            "object_prompt": self.meta.object_prompt,
            "task": self.meta.task,
            "ground_truth": self.ground_truth_path.exists(),
        }


def bundle_spec(bundle: Bundle) -> tuple | None:
    """What another process needs to read ``bundle``'s frames from its open decoded-frame cache (a
    picklable tuple, with the bundle's meta as it is here, e.g. a camera override), or None when no
    cache is open."""
    files = bundle._frame_cache_files
    if bundle._mm_color is None or files is None:
        return None
    return (str(bundle.root), bundle.meta, [str(p) for p in bundle._color_files or []] or None,
            None if bundle._video is None else str(bundle._video), [str(p) for p in bundle._depth_files or []],
            str(files[0]), None if files[1] is None else str(files[1]))


_SPEC_BUNDLES: dict[str, Bundle] = {}


def bundle_from_spec(spec: tuple) -> Bundle | None:
    """The bundle of :func:`bundle_spec` reading its frames from that decoded-frame cache (kept for the next
    call with the same spec); None when the cache files cannot be mapped (frames are never decoded here)."""
    key = repr((spec[0], spec[1].to_json(), spec[5], spec[6], len(spec[2] or []), len(spec[4])))
    b = _SPEC_BUNDLES.get(key)
    if b is not None:
        return b
    _SPEC_BUNDLES.clear()
    root, meta, colors, video, depths, pc, pd = spec
    b = Bundle(Path(root), meta, [Path(p) for p in colors] if colors else None, Path(video) if video else None,
               [Path(p) for p in depths])
    n, h, w = len(b), meta.height, meta.width
    try:
        mc = np.load(pc, mmap_mode="c")
        md = np.load(pd, mmap_mode="c") if pd is not None else None
    except (OSError, ValueError):
        return None
    if mc.shape != (n, h, w, 3) or (md is None) != (not b.has_depth) or (md is not None and md.shape != (n, h, w)):
        return None
    b._mm_color, b._mm_depth = np.asarray(mc), None if md is None else np.asarray(md)
    b._frame_cache_files = (Path(pc), None if pd is None else Path(pd))
    _SPEC_BUNDLES[key] = b
    return b
