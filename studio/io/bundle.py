"""The demonstration bundle: the studio's input contract.

A bundle is a folder::

    meta.json            fps, width, height, K (3x3), depth_scale (m per unit), T_world_camera (4x4),
                         object_prompt, optional task, distortion, tag_size (m)
    color/000000.png     RGB frames (PNG or JPG), or a single color.mp4
    depth/000000.png     uint16 depth aligned to colour, 0 = no reading
    ground_truth.json    optional (synthetic demonstrations)

``T_world_camera`` maps OpenCV optical-frame camera coordinates (x right, y down, z forward) to the
world frame (z up). Frames load lazily: nothing but the file list is read until a frame is asked for.

Decoded-frame cache: :meth:`Bundle.write_frame_cache` decodes every frame once into two raw arrays
(``<key>.color.npy`` uint8 (N, H, W, 3) RGB and ``<key>.depth.npy`` uint16 (N, H, W)) under
:func:`frame_cache_dir`; :meth:`Bundle.open_frame_cache` maps them (``np.load(mmap_mode="c")``), after which
``color(i)`` / ``depth_raw(i)`` are memory reads (about 0.1 ms instead of 11.5 ms of PNG decoding per
frame). ``<key>`` hashes the bundle's resolved path, size and every frame file's name, size and mtime, so
an edited, added or replaced frame file makes a new key (the old entry is evicted by the size budget).
``STUDIO_FRAME_CACHE`` = a folder, or ``off``; ``STUDIO_FRAME_CACHE_GB`` = the budget (default 4).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import BundleError
from studio.transforms import is_rigid

IMAGE_EXTS = (".png", ".jpg", ".jpeg")
FRAME_CACHE_ENV = "STUDIO_FRAME_CACHE"
FRAME_CACHE_BUDGET_ENV = "STUDIO_FRAME_CACHE_GB"
_OFF = ("", "0", "off", "no", "false", "none")
_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", None)   # OpenCV >= 4.10 decodes straight to RGB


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
_FRAME_RE = re.compile(r"^(\d+)\.(png|jpg|jpeg)$", re.IGNORECASE)


@dataclass(frozen=True)
class BundleMeta:
    """Everything in ``meta.json``.

    K: (3, 3) colour intrinsics in pixels. depth_scale: metres per depth unit (0.001 for mm).
    T_world_camera: (4, 4) camera optical frame -> world (z up), metres.
    """

    fps: float
    width: int
    height: int
    K: np.ndarray
    depth_scale: float
    T_world_camera: np.ndarray
    object_prompt: str
    task: str | None = None
    distortion: list[float] | None = None
    tag_size: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    tag_sizes: dict[int, float] | None = None     # per tag id (m), beats tag_size (studio.perception.tag_sizes)

    def to_json(self) -> dict[str, Any]:
        """The ``meta.json`` dictionary (plain lists, no numpy)."""
        out: dict[str, Any] = {
            "fps": float(self.fps),
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, dtype=float).tolist(),
            "depth_scale": float(self.depth_scale),
            "T_world_camera": np.asarray(self.T_world_camera, dtype=float).tolist(),
            "object_prompt": self.object_prompt,
        }
        if self.task is not None:
            out["task"] = self.task
        if self.distortion is not None:
            out["distortion"] = list(self.distortion)
        if self.tag_size is not None:
            out["tag_size"] = float(self.tag_size)
        if self.tag_sizes:
            out["tag_sizes"] = {str(int(k)): float(v) for k, v in sorted(self.tag_sizes.items())}
        out.update(self.extra)
        return out


def _number(d: dict, key: str, problems: list[str], kind=float) -> Any:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        problems.append(f"meta.json: '{key}' must be a number, got {v!r}; set it, e.g. \"{key}\": 30")
        return None
    if kind is int and float(v) != int(v):
        problems.append(f"meta.json: '{key}' must be a whole number of pixels, got {v!r}")
        return None
    return kind(v)


def parse_meta(d: Any) -> tuple[BundleMeta | None, list[str]]:
    """Validate a ``meta.json`` dictionary. Returns (meta or None, problems)."""
    problems: list[str] = []
    if not isinstance(d, dict):
        return None, ["meta.json: must hold a JSON object {\"fps\": ..., \"K\": ..., ...}"]
    for key in ("fps", "width", "height", "K", "depth_scale", "T_world_camera", "object_prompt"):
        if key not in d:
            problems.append(f"meta.json: '{key}' is missing; add it (see README, 'Demonstration bundle')")
    if problems:
        return None, problems
    fps = _number(d, "fps", problems)
    if fps is not None and not (fps > 0 and np.isfinite(fps)):
        problems.append(f"meta.json: 'fps' must be > 0, got {fps}; set the camera's frame rate, e.g. 30")
    width = _number(d, "width", problems, int)
    height = _number(d, "height", problems, int)
    for name, v in (("width", width), ("height", height)):
        if v is not None and v <= 0:
            problems.append(f"meta.json: '{name}' must be > 0 pixels, got {v}")
    depth_scale = _number(d, "depth_scale", problems)
    if depth_scale is not None and not (depth_scale > 0 and np.isfinite(depth_scale)):
        problems.append(f"meta.json: 'depth_scale' must be > 0 metres per unit, got {depth_scale}; use 0.001 for millimetres")
    try:
        K = np.asarray(d["K"], dtype=float)
    except (TypeError, ValueError):
        K = np.zeros(0)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        problems.append(f"meta.json: 'K' must be a 3x3 matrix [[fx,0,cx],[0,fy,cy],[0,0,1]], got shape {K.shape}")
    elif K[0, 0] <= 0 or K[1, 1] <= 0:
        problems.append(f"meta.json: 'K' focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}; check the calibration")
    elif not np.allclose(K[2], [0, 0, 1]):
        problems.append("meta.json: 'K' last row must be [0, 0, 1]")
    try:
        T = np.asarray(d["T_world_camera"], dtype=float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4):
        problems.append(f"meta.json: 'T_world_camera' must be a 4x4 matrix, got shape {T.shape}")
    elif not is_rigid(T, tol=1e-3):
        problems.append(
            "meta.json: 'T_world_camera' is not a rigid transform (rotation not orthonormal with det +1, "
            "or last row not [0,0,0,1]); re-export the extrinsic calibration"
        )
    prompt = d.get("object_prompt")
    if not isinstance(prompt, str) or not prompt.strip():
        problems.append("meta.json: 'object_prompt' must be a non-empty text such as \"green stuffed toy\"")
    distortion = d.get("distortion")
    if distortion is not None:
        try:
            distortion = [float(x) for x in distortion]
        except (TypeError, ValueError):
            problems.append("meta.json: 'distortion' must be a list of numbers (OpenCV k1 k2 p1 p2 [k3 ...])")
    tag_size = d.get("tag_size")
    if tag_size is not None and (isinstance(tag_size, bool) or not isinstance(tag_size, (int, float)) or tag_size <= 0):
        problems.append(f"meta.json: 'tag_size' must be a positive length in metres, got {tag_size!r}")
    tag_sizes = _parse_tag_sizes(d.get("tag_sizes"), problems)
    task = d.get("task")
    if task is not None and not isinstance(task, str):
        problems.append("meta.json: 'task' must be a text such as \"pick_place\"")
    if problems:
        return None, problems
    known = {"fps", "width", "height", "K", "depth_scale", "T_world_camera", "object_prompt", "task", "distortion", "tag_size",
             "tag_sizes"}
    meta = BundleMeta(
        fps=fps, width=width, height=height, K=K, depth_scale=depth_scale, T_world_camera=T,
        object_prompt=prompt.strip(), task=task, distortion=distortion,
        tag_size=float(tag_size) if tag_size is not None else None,
        extra={k: v for k, v in d.items() if k not in known}, tag_sizes=tag_sizes,
    )
    return meta, []


def _parse_tag_sizes(v: Any, problems: list[str]) -> dict[int, float] | None:
    """``meta.json``'s ``tag_sizes`` (``{"10": 0.034}``: tag id -> black square in metres), or None; each
    bad entry is added to ``problems`` with the fix."""
    if v is None:
        return None
    fix = 'give the black square of each tag id in metres, e.g. "tag_sizes": {"10": 0.034}'
    if not isinstance(v, dict):
        problems.append(f"meta.json: 'tag_sizes' must map tag ids to sizes; {fix}")
        return None
    out: dict[int, float] = {}
    for k, size in v.items():
        ok_id = isinstance(k, str) and k.strip().isdigit()
        ok_size = isinstance(size, (int, float)) and not isinstance(size, bool) and 0 < size <= 1
        if not (ok_id and ok_size):
            problems.append(f"meta.json: 'tag_sizes' entry {k!r}: {size!r} is not a tag id and a size in metres "
                            f"(0 < size <= 1); {fix}")
            continue
        out[int(k)] = float(size)
    return out or None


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


def _check_image(path: Path, root: Path, shape: tuple[int, int], depth: bool, problems: list[str]) -> None:
    rel = path.relative_to(root)
    data = path.read_bytes() if path.exists() else b""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        problems.append(f"{rel}: cannot be read (empty, truncated or not an image); replace or re-export it")
        return
    if path.suffix.lower() == ".png" and not data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82"):
        problems.append(f"{rel}: PNG is truncated (no end marker); re-export it")
        return
    if depth:
        if img.dtype != np.uint16 or img.ndim != 2:
            kind = f"{img.dtype}, {img.shape[2] if img.ndim == 3 else 1} channel(s)"
            problems.append(f"{rel}: depth must be a single-channel uint16 PNG (got {kind}); save depth in depth units, e.g. mm")
            return
    if img.shape[:2] != shape:
        problems.append(
            f"{rel}: size {img.shape[1]}x{img.shape[0]} differs from meta.json's {shape[1]}x{shape[0]}; "
            "fix meta.json's width/height or resize the frames"
        )


def open_bundle(path: str | os.PathLike, deep: bool = False) -> Bundle:
    """Open and validate the bundle at ``path``.

    ``deep`` decodes every frame to find truncated files and size mismatches (slow on long videos);
    otherwise only the first and last frames are decoded. Raises :class:`BundleError` listing every
    problem found.
    """
    root = Path(path)
    if not root.exists():
        raise BundleError(f"{root}: no such folder; give the path of a bundle folder (see 'studio synth' to make one)")
    if not root.is_dir():
        raise BundleError(f"{root}: is a file, not a bundle folder; import recordings with 'studio import'")
    meta_path = root / "meta.json"
    if not meta_path.exists():
        raise BundleError(f"{root}/meta.json: missing; every bundle needs one (see README, 'Demonstration bundle')")
    try:
        raw = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise BundleError(f"meta.json: not valid JSON ({e}); fix the file") from None
    meta, problems = parse_meta(raw)
    color_files = _list_frames(root / "color", problems, "color")
    video = root / "color.mp4" if (root / "color.mp4").is_file() else None
    depth_files = _list_frames(root / "depth", problems, "depth")
    if color_files and video is not None:
        problems.append("color/ and color.mp4 both exist; keep one of them")
    if not color_files and video is None:
        problems.append("bundle is empty: no color/000000.png ... frames and no color.mp4; add the colour frames")
    if meta is None:
        if color_files and depth_files and len(color_files) != len(depth_files):
            problems.append(f"depth/ has {len(depth_files)} frames but colour has {len(color_files)}; "
                            "depth must be aligned one-to-one with colour")
        raise BundleError(problems)
    shape = (meta.height, meta.width)
    n_color = len(color_files)
    if video is not None and not color_files:
        cap = cv2.VideoCapture(str(video))
        if not cap.isOpened():
            problems.append("color.mp4: cannot be opened; re-encode it as H.264 or MJPEG, or export PNG frames")
        else:
            n_color = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            if (h, w) != shape:
                problems.append(f"color.mp4: size {w}x{h} differs from meta.json's {shape[1]}x{shape[0]}")
            if n_color <= 0:
                problems.append("color.mp4: holds no frames")
        cap.release()
    if depth_files and n_color and len(depth_files) != n_color:
        problems.append(
            f"depth/ has {len(depth_files)} frames but colour has {n_color}; depth must be aligned one-to-one with colour"
        )
    for files, is_depth in ((color_files, False), (depth_files, True)):
        if not files:
            continue
        check = files if deep else sorted({files[0], files[-1]})
        for p in check:
            _check_image(p, root, shape, is_depth, problems)
    if problems:
        raise BundleError(problems)
    b = Bundle(root, meta, color_files or None, video if not color_files else None, depth_files)
    b.open_frame_cache()     # frames decoded before (by any process) are memory reads
    return b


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
