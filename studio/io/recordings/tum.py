"""Import of a TUM RGB-D benchmark folder (the most used public RGB-D format): ``rgb.txt`` and ``depth.txt``
(``timestamp filename`` per line, ``#`` comments), ``rgb/*.png`` colour and ``depth/*.png`` uint16 depth
registered to colour, 5000 units per metre (``depth_scale`` 0.0002 m).

Frames are paired by timestamp as the benchmark's ``associate.py`` does (nearest, one-to-one, at most
``max_pair_dt`` = 0.02 s apart by default), or taken from an ``associations.txt`` / ``associate.txt`` written by
it (``t_rgb rgb/... t_depth depth/...``). Intrinsics: the benchmark's published colour calibration of the
sensor named in the folder name (``freiburg1``, ``freiburg2``, ``freiburg3``), else the ROS default Kinect
intrinsics (fx = fy = 525, cx 319.5, cy 239.5), said in the report; a ``meta.json``-style ``camera.json``
(``{"K": 3x3, "distortion": [...]}``) in the folder wins over both.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import RecordingError
from studio.io.bundle import BundleMeta, BundleWriter
from studio.io.recordings.output import DEFAULT_T_WORLD_CAMERA, ImportReport, _destination
from studio.io.recordings.timing import estimate_fps, pair_frames

DEPTH_SCALE = 1.0 / 5000.0   # m per unit
MAX_PAIR_DT = 0.02           # s, associate.py's default max_difference
#: fx, fy, cx, cy, distortion k1 k2 p1 p2 k3 of the benchmark's colour cameras (vision.in.tum.de "File Formats")
CALIBRATION = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]),
    "freiburg2": (520.9, 521.0, 325.1, 249.7, [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]),
    "freiburg3": (535.4, 539.2, 320.1, 247.6, None),
}
ROS_DEFAULT = (525.0, 525.0, 319.5, 239.5, None)


def is_tum_folder(path: str | Path) -> bool:
    """A folder with ``rgb.txt`` and ``depth.txt``."""
    p = Path(path).expanduser()
    return p.is_dir() and (p / "rgb.txt").is_file() and (p / "depth.txt").is_file()


def read_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """(timestamps ns, file names) of a TUM list file; a malformed line raises naming the file and the line."""
    times, files = [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            times.append(int(round(float(parts[0]) * 1e9)))
            files.append(parts[1])
        except (ValueError, IndexError):
            raise RecordingError(f"{path}:{n}: expected 'timestamp filename', got {line[:60]!r}; fix or remove the "
                                 "line") from None
    return np.asarray(times, np.int64), files


def _associations(root: Path) -> list[tuple[str, str]] | None:
    for name in ("associations.txt", "associate.txt", "association.txt"):
        p = root / name
        if p.is_file():
            rows = [ln.split() for ln in p.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
            pairs = [(r[1], r[3]) for r in rows if len(r) >= 4]
            if not pairs:
                raise RecordingError(f"{p}: no 't_rgb rgb_file t_depth depth_file' lines; fix it or remove it (frames "
                                     "are then associated by timestamp)")
            return pairs
    return None


def _intrinsics(root: Path, msgs: list[str]) -> tuple[np.ndarray, list[float] | None]:
    cam = root / "camera.json"
    if cam.is_file():
        try:
            d = json.loads(cam.read_text())
            K = np.asarray(d["K"], float).reshape(3, 3)
        except (ValueError, KeyError, TypeError):
            raise RecordingError(f"{cam}: expected {{\"K\": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}}; fix it") from None
        msgs.append(f"intrinsics from {cam.name}")
        return K, d.get("distortion")
    name = root.resolve().name.lower()
    key = next((k for k in CALIBRATION if k in name), None)
    fx, fy, cx, cy, dist = CALIBRATION[key] if key else ROS_DEFAULT
    msgs.append(f"intrinsics: the TUM benchmark's {key} colour calibration (fx {fx}, fy {fy})" if key else
                "intrinsics: the folder name names no TUM sensor (freiburg1/2/3): the ROS default Kinect intrinsics "
                "(fx = fy = 525, cx 319.5, cy 239.5) were assumed; put camera.json with K in the folder to set them")
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), dist


def _pairs(root: Path, max_pair_dt: float | None, msgs: list[str]) -> tuple[list[tuple[str, str]], np.ndarray]:
    ct, cf = read_list(root / "rgb.txt")
    dt, df = read_list(root / "depth.txt")
    if not len(ct):
        raise RecordingError(f"{root / 'rgb.txt'}: lists no colour image; it should hold 'timestamp rgb/FILE.png' lines")
    given = _associations(root)
    if given is not None:
        msgs.append(f"{len(given)} colour/depth pairs from the associations file")
        t_of = dict(zip(cf, ct, strict=True))
        return given, np.asarray([t_of.get(c, 0) for c, _d in given], np.int64)
    max_dt = MAX_PAIR_DT if max_pair_dt is None else max_pair_dt
    pairs = pair_frames(ct, dt, int(round(max_dt * 1e9)))
    if not pairs:
        raise RecordingError(f"{root}: no rgb.txt entry has a depth.txt entry within {max_dt * 1000:.0f} ms; check the "
                             "timestamps or raise max_pair_dt (studio import --max-pair-dt S)")
    msgs.append(f"paired {len(pairs)} of {len(ct)} colour frames with depth by timestamp (within {max_dt * 1000:.0f} ms, "
                f"as associate.py)")
    return [(cf[c], df[d]) for c, d in pairs], np.asarray([ct[c] for c, _d in pairs], np.int64)


def import_tum(folder: str | Path, out: str | Path, on_frame: Callable[[], Any] | None = None,
               object_prompt: str = "object", T_world_camera: np.ndarray | None = None,
               max_pair_dt: float | None = None, frame_cache: bool = False) -> ImportReport:
    """Convert a TUM RGB-D folder into a bundle at ``out`` (see the module docstring)."""
    root = Path(folder).expanduser()
    dst = _destination(out, root)
    msgs: list[str] = []
    K, dist = _intrinsics(root, msgs)
    pairs, times = _pairs(root, max_pair_dt, msgs)
    first = cv2.imread(str(root / pairs[0][0]), cv2.IMREAD_COLOR)
    if first is None:
        raise RecordingError(f"{root / pairs[0][0]}: missing or not an image; the folder is incomplete (rgb.txt lists it)")
    h, w = first.shape[:2]
    fps = estimate_fps(times) or 30.0
    msgs.append(f"fps {fps:.3f} from the median colour timestamp spacing; depth 5000 units per metre "
                "(depth_scale 0.0002)")
    if T_world_camera is None:
        msgs.append("T_world_camera is unknown: set to a default guess; set the real camera pose in meta.json or in "
                    "the studio (groundtruth.txt is the motion-capture trajectory, not a table frame)")
    meta = BundleMeta(fps=float(fps), width=w, height=h, K=K, depth_scale=DEPTH_SCALE,
                      T_world_camera=T_world_camera if T_world_camera is not None else DEFAULT_T_WORLD_CAMERA,
                      object_prompt=object_prompt, distortion=dist,
                      extra={"source": {"recording": root.name, "format": "tum_rgbd"}})
    bad = 0
    with BundleWriter(dst, meta, frame_cache=frame_cache) as writer:
        for cfile, dfile in pairs:
            bgr = cv2.imread(str(root / cfile), cv2.IMREAD_COLOR)
            d = cv2.imread(str(root / dfile), cv2.IMREAD_UNCHANGED)
            if bgr is None or d is None or d.dtype != np.uint16 or bgr.shape[:2] != (h, w) or d.shape[:2] != (h, w):
                bad += 1
                continue
            writer.add(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), d)
            if on_frame is not None:
                on_frame()
        if bad == len(pairs):
            raise RecordingError(f"{root}: none of the {len(pairs)} frames could be read (16-bit depth PNGs of the "
                                 "colour size are expected)")
        path = writer.close()
    if bad:
        msgs.append(f"dropped {bad} frames whose images are missing, unreadable or of another size")
    return ImportReport(path=path, frames=len(pairs) - bad, messages=msgs, color_topic="rgb.txt",
                        depth_topic="depth.txt", info_topic="", fps=float(fps), dropped=bad)
