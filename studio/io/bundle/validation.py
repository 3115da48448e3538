"""Opening a bundle folder with every problem listed: :func:`open_bundle` checks ``meta.json``, the frame
files (names, counts, sizes; ``deep``: every image's shape and type) and raises one
:class:`studio.errors.BundleError` naming each problem and its fix.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import BundleError

from studio.io.bundle.meta import parse_meta
from studio.io.bundle.reading import Bundle, _list_frames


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
    raw = _read_meta_json(root)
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
    n_color = _video_frames(video, shape, problems) if video is not None and not color_files else len(color_files)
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


def _read_meta_json(root: Path) -> Any:
    """The parsed ``meta.json`` of the bundle folder ``root``; a :class:`BundleError` naming the fix when the
    folder or the file is missing or the JSON does not parse."""
    if not root.exists():
        raise BundleError(f"{root}: no such folder; give the path of a bundle folder (see 'studio synth' to make one)")
    if not root.is_dir():
        raise BundleError(f"{root}: is a file, not a bundle folder; import recordings with 'studio import'")
    meta_path = root / "meta.json"
    if not meta_path.exists():
        raise BundleError(f"{root}/meta.json: missing; every bundle needs one (see README, 'Demonstration bundle')")
    try:
        return json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise BundleError(f"meta.json: not valid JSON ({e}); fix the file") from None


def _video_frames(video: Path, shape: tuple[int, int], problems: list[str]) -> int:
    """The frame count of ``color.mp4`` (0 when it cannot be opened); its size checked against ``shape``
    (height, width px), problems added."""
    n = 0
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        problems.append("color.mp4: cannot be opened; re-encode it as H.264 or MJPEG, or export PNG frames")
    else:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (h, w) != shape:
            problems.append(f"color.mp4: size {w}x{h} differs from meta.json's {shape[1]}x{shape[0]}")
        if n <= 0:
            problems.append("color.mp4: holds no frames")
    cap.release()
    return n
