"""Benchmark of the AprilTag detectors on the real photos in ``../shared/data`` (see its PROVENANCE.md).

``bench_tags_real()`` prints one table and returns its rows. The loaders here are shared with
tests/test_tags.py. Datasets:

- ``dt``: 15 Duckietown/lab photos; a tag counts as found when its id is in the lists of
  ``shared/README.md``, and ``expected`` is the union of what the detectors find.
- ``umich``: 3 photos with the AprilTag library's reference corners (47 tags); found = matched within
  1.5 px in the same corner order; ``corner_px`` is the median worst-corner distance of the matches.
- ``visp`` and ``visp 1/3``: the 33-frame RGB-D sequence at full size and downscaled to a third (tags of
  ~17 px); found = ViSP's detections matched by id; pose errors against ViSP's ``cMo`` (an image-only
  estimate from the same AprilTag corners), image-only and depth-refined; ``range_ratio`` = depth-refined
  range / ViSP's (the depth sensor's scale against the nominal tag size).
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import cv2
import numpy as np

from studio.errors import StudioError
from studio.perception.tags import TagDetector
from studio.transforms import rotation_angle

DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
DT_IDS = {"test_image.png": {60, 82, 318, 328, 387}, "multiple": {22, 24, 58, 85, 144, 198}, "rotation": {76}}


def _folder(data_dir: Path | None, name: str) -> Path:
    p = Path(data_dir or DEFAULT_DATA) / name
    if not p.is_dir():
        raise StudioError(f"test data {p} not found: put shared/data beside the checkout or pass data_dir")
    return p


def dt_ids_allowed(name: str) -> set[int]:
    """Ids ``shared/README.md`` lists for a dt-apriltags-test image."""
    if name == "test_image.png":
        return DT_IDS["test_image.png"]
    return DT_IDS["multiple" if "multiple" in name else "rotation"]


def dt_images(data_dir: Path | None = None) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """``[(file name, grey image, K (3, 3), tag size m)]`` of dt-apriltags-test (test_info.yaml read by regex)."""
    root = _folder(data_dir, "dt-apriltags-test")
    groups = {}
    for block in re.split(r"\n(?=\S)", (root / "test_info.yaml").read_text()):
        k = re.search(r"K:\s*\[([^\]]+)\]", block)
        s = re.search(r"tag_size:\s*([\d.]+)", block)
        if k and s:
            K = np.array([float(x) for x in k.group(1).split(",")]).reshape(3, 3)
            for f in re.findall(r"(test_image[\w\-]*\.png)", block):
                groups[f] = (K, float(s.group(1)))
    out = []
    for path in sorted(root.glob("test_image*.png")):
        K, s = groups[path.name]
        out.append((path.name, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), K, s))
    return out


def umich_images(data_dir: Path | None = None) -> list[tuple[str, np.ndarray, list[np.ndarray]]]:
    """``[(file name, RGB image, reference corners [(4, 2)])]``; corners in our order TL, TR, BR, BL and
    pixel convention: the files list the AprilTag library's p[0..3] = BL, BR, TR, TL, pixel centres at +0.5."""
    root = _folder(data_dir, "umich-apriltag-test")
    out = []
    for jpg in sorted(root.glob("*.jpg")):
        refs = []
        for line in jpg.with_suffix(".txt").read_text().splitlines():
            nums = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", line)]
            if len(nums) == 9:
                refs.append(np.array(nums[1:]).reshape(4, 2)[::-1] - 0.5)
        out.append((jpg.name, cv2.cvtColor(cv2.imread(str(jpg)), cv2.COLOR_BGR2RGB), refs))
    return out


def corner_match_errors(found, refs: list[np.ndarray]) -> np.ndarray:
    """Per reference quad (4, 2): worst corner distance (px) to the closest detection, corners in order."""
    return np.array([min([np.linalg.norm(d.corners - r, axis=1).max() for d in found], default=np.inf)
                     for r in refs])


def visp_sequence(data_dir: Path | None = None) -> dict:
    """The visp-rbt-rgbd frames: ``K``, ``tag_size`` (m), ``frames`` = [(frame index, RGB, depth (H, W) float32
    m, NaN = missing)], ``detections`` (ViSP's per frame, by tag id string) and ``grid`` (board poses)."""
    root = _folder(data_dir, "visp-rbt-rgbd")
    cam = json.loads((root / "cam.json").read_text())
    K = np.array([[cam["px"], 0.0, cam["u0"]], [0.0, cam["py"], cam["v0"]], [0.0, 0.0, 1.0]])
    data = json.loads((root / "apriltag_data.json").read_text())
    frames = []
    for png in sorted(root.glob("color_image_*.png")):
        f = int(re.search(r"(\d+)\.png$", png.name).group(1))
        rgb = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
        with np.load(root / f"depth_image_{f:04d}.npz") as z:
            raw = z["data"]  # only this key: 'timestamp' has a dtype numpy cannot parse
        depth = raw.astype(np.float32) * float(cam["depthScale"])
        depth[raw == 0] = np.nan
        frames.append((f, rgb, depth))
    return dict(K=K, tag_size=float(data["tag_size"]), frames=frames, detections=data["detections"],
                grid=data["grid"])


def visp_errors(seq: dict, detector: TagDetector, scale: int = 1, depth: bool = True) -> tuple[np.ndarray, float]:
    """Pose errors against ViSP's ``cMo`` on frames downscaled by ``scale``, and the median ms per frame.

    Rows per detection ViSP also has: image-only position error (m), rotation error (rad), depth-refined
    position error, rotation error, range ratio refined / ViSP, angle of the image-only and refined
    tag normal to the board's (deg, from ViSP's board pose ``grid``), refined flag (0/1).
    """
    K = seq["K"].copy()
    if scale > 1:
        K[:2] /= scale
        K[:2, 2] = (seq["K"][:2, 2] + 0.5) / scale - 0.5
    rows, times = [], []
    for f, rgb, dep in seq["frames"]:
        if scale > 1:
            rgb = cv2.resize(rgb, (rgb.shape[1] // scale, rgb.shape[0] // scale), interpolation=cv2.INTER_AREA)
            dep = dep[scale // 2::scale, scale // 2::scale]
        ref = seq["detections"][f]
        board_z = np.array(seq["grid"][f])[:3, 2]
        t0 = time.perf_counter()
        found = detector.detect(rgb, K, seq["tag_size"], depth=dep if depth else None)
        times.append(time.perf_counter() - t0)
        for d in found:
            if str(d.id) not in ref or d.T_camera_tag is None:
                continue
            G = np.array(ref[str(d.id)]["cMo"])
            Ti, Td = d.T_camera_tag_image, d.T_camera_tag
            rows.append((np.linalg.norm(Ti[:3, 3] - G[:3, 3]), rotation_angle(Ti[:3, :3], G[:3, :3]),
                         np.linalg.norm(Td[:3, 3] - G[:3, 3]), rotation_angle(Td[:3, :3], G[:3, :3]),
                         np.linalg.norm(Td[:3, 3]) / np.linalg.norm(G[:3, 3]),
                         np.degrees(np.arccos(min(1.0, abs(Ti[:3, 2] @ board_z)))),
                         np.degrees(np.arccos(min(1.0, abs(Td[:3, 2] @ board_z)))), float(d.refined_with_depth)))
    return np.array(rows).reshape(-1, 8), 1e3 * float(np.median(times))


def _configs() -> dict[str, TagDetector]:
    return {
        "apriltag (default)": TagDetector("apriltag"),
        "apriltag decimate 2": TagDetector("apriltag", quad_decimate=2.0),
        "opencv subpix": TagDetector("opencv", corner_refine="subpix"),
        "opencv apriltag-refine": TagDetector("opencv", corner_refine="apriltag"),
    }


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, 1e3 * (time.perf_counter() - t0)


def bench_tags_real(data_dir: Path | str | None = None, print_table: bool = True) -> list[dict]:
    """Compare the detectors on the real photos; print a table and return its rows.

    Each row: ``detector``, ``dataset``, ``found``, ``expected``, ``false`` (ids not in the lists),
    ``ms`` (median per frame, image only), and where they apply ``corner_px``, ``pos_mm``/``rot_rad``
    (image-only, medians vs ViSP), ``pos_mm_depth``/``rot_rad_depth``/``ms_depth`` (depth-refined),
    ``range_ratio`` and ``board_normal_max_deg``/``board_normal_max_deg_depth``.
    """
    data_dir = Path(data_dir) if data_dir else None
    dets = _configs()
    rows: list[dict] = []

    dt = dt_images(data_dir)
    found_dt = {name: [] for name in dets}
    for name, det in dets.items():
        for fname, gray, K, s in dt:
            ids, ms = _timed(lambda g=gray, k=K, sz=s, det=det: {d.id for d in det.detect(g, k, sz)})
            found_dt[name].append((fname, ids, ms))
    union = [set().union(*(found_dt[n][i][1] for n in dets)) & dt_ids_allowed(dt[i][0]) for i in range(len(dt))]
    for name in dets:
        ok = sum(len(ids & union[i]) for i, (_, ids, _) in enumerate(found_dt[name]))
        false = sum(len(ids - dt_ids_allowed(f)) for f, ids, _ in found_dt[name])
        rows.append(dict(detector=name, dataset="dt", found=ok, expected=sum(map(len, union)), false=false,
                         ms=float(np.median([ms for *_, ms in found_dt[name]]))))

    um = umich_images(data_dir)
    for name, det in dets.items():
        errs, times = [], []
        for _, rgb, refs in um:
            found, ms = _timed(det.detect_corners, rgb)
            errs.append(corner_match_errors(found, refs))
            times.append(ms)
        e = np.concatenate(errs)
        rows.append(dict(detector=name, dataset="umich", found=int(np.sum(e < 1.5)), expected=len(e), false=None,
                         ms=float(np.median(times)), corner_px=float(np.median(e[e < 1.5]))))

    seq = visp_sequence(data_dir)
    n_ref = sum(len(seq["detections"][f]) for f, *_ in seq["frames"])
    for scale in (1, 3):
        for name, det in dets.items():
            img, ms = visp_errors(seq, det, scale, depth=False)
            dep, ms_d = visp_errors(seq, det, scale, depth=True)
            rows.append(dict(detector=name, dataset="visp" if scale == 1 else f"visp 1/{scale}", found=len(img),
                             expected=n_ref, false=None, ms=ms, ms_depth=ms_d,
                             pos_mm=1e3 * float(np.median(img[:, 0])), rot_rad=float(np.median(img[:, 1])),
                             pos_mm_depth=1e3 * float(np.median(dep[:, 2])), rot_rad_depth=float(np.median(dep[:, 3])),
                             range_ratio=float(np.median(dep[:, 4])), refined=float(np.mean(dep[:, 7])),
                             board_normal_max_deg=float(np.max(img[:, 5])),
                             board_normal_max_deg_depth=float(np.max(dep[:, 6]))))
    if print_table:
        print(format_table(rows))
    return rows


def format_table(rows: list[dict]) -> str:
    """Plain-text table of :func:`bench_tags_real` rows."""

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    head = (f"{'dataset':<9} {'detector':<23} {'found':>9} {'false':>5} {'ms':>6} {'corner':>6} {'pos mm':>7} "
            f"{'rot rad':>7} | {'depth:':<6} {'pos mm':>7} {'rot rad':>7} {'ms':>6} {'range':>6} {'normal max deg':>14}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['dataset']:<9} {r['detector']:<23} {str(r['found']) + '/' + str(r['expected']):>9} "
            f"{f(r.get('false'), 'd'):>5} {r['ms']:>6.1f} {f(r.get('corner_px'), '.2f'):>6} "
            f"{f(r.get('pos_mm'), '.1f'):>7} {f(r.get('rot_rad'), '.3f'):>7} | {'':<6} "
            f"{f(r.get('pos_mm_depth'), '.1f'):>7} {f(r.get('rot_rad_depth'), '.3f'):>7} {f(r.get('ms_depth'), '.1f'):>6} "
            f"{f(r.get('range_ratio'), '.3f'):>6} "
            + ("-" if "board_normal_max_deg" not in r else
               f"{r['board_normal_max_deg']:.0f} -> {r['board_normal_max_deg_depth']:.0f}").rjust(14))
    lines.append("found: dt = ids of shared/README.md (expected: union over detectors); umich = reference tags "
                 "within 1.5 px; visp = ViSP's detections. pos/rot: medians vs ViSP's image-only cMo; "
                 "range = depth-refined range / ViSP's; normal max = worst angle to the board's normal, "
                 "image-only -> depth-refined.")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    bench_tags_real()
