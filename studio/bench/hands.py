"""``studio bench hands``: the hand detectors on synthetic and real data, and the extraction's speed.

Figures (each printed with the load average):

- synthetic (``studio synth`` pick_place / box_open / tongs, benchmark seeds 0..N-1, rendered once into
  ``--data``; the learned detector was never tuned on them, the built-in one was tuned on seeds >= 100): per
  detector, the share of frames with hand box IoU >= 0.5 among frames where the hand is at least half in
  view (>= 11 of its 21 true landmarks inside the image), the median IoU, and for ``auto`` which detector
  made the boxes;
- real video (``/work/shared/data/dex-retargeting-hand``, 621 frames 1280x720, one hand in every frame, no
  labels): detection rate, share of boxes holding all their keypoints, and a contact sheet JPEG of boxes and
  keypoints in the output folder;
- ViSP RGB-D (``/work/shared/data/visp-rbt-rgbd``, 33 frames, no hand): frames with a hand (target 0);
- speed: whole :func:`studio.pipeline.extract` frames/s at 640x480 (cached frames, worker process up, the
  median of ``--repeats`` runs) per detector, and the learned models' ms per call (one thread).
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS = ("pick_place", "box_open", "tongs")
DETECTORS = ("builtin", "learned", "auto")
DATA = Path(os.environ.get("STUDIO_SHARED_DATA", "/work/shared/data"))
#: MediaPipe's hand skeleton (pairs of landmark indices) for the contact sheet
BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (5, 9), (9, 10), (10, 11), (11, 12),
         (9, 13), (13, 14), (14, 15), (15, 16), (13, 17), (0, 17), (17, 18), (18, 19), (19, 20)]


def _iou(a, b) -> float:
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def half_in_view(gt: dict, k: int) -> bool:
    """The synthetic hand is at least half in view in frame ``k``: >= 11 of its 21 landmarks inside the image."""
    kp = (gt.get("hand_keypoints_px") or [None] * (k + 1))[k]
    if kp is None:
        return gt["hand_box"][k] is not None
    kp = np.asarray(kp, float)
    inside = (kp[:, 0] >= 0) & (kp[:, 0] < gt["width"]) & (kp[:, 1] >= 0) & (kp[:, 1] < gt["height"])
    return int(inside.sum()) >= 11


def synthetic_scores(bundle, dets) -> dict:
    """IoU >= 0.5 rate and median IoU over the frames where the hand is half in view; detector counts."""
    gt = bundle.ground_truth()
    ious = [_iou(None if d is None else d.box, gt["hand_box"][k]) for k, d in enumerate(dets)
            if gt["hand_box"][k] is not None and half_in_view(gt, k)]
    src: dict[str, int] = {}
    for d in dets:
        key = "none" if d is None else str(d.detector)
        src[key] = src.get(key, 0) + 1
    a = np.array(ious)
    return {"n": len(a), "rate": float(np.mean(a >= 0.5)) if len(a) else float("nan"),
            "iou_med": float(np.median(a)) if len(a) else float("nan"), "sources": src}


def _bench_synthetic(seeds: int, frames: int, data: Path) -> None:
    from studio.bench.perception import ensure_bundles
    from studio.io import open_bundle
    from studio.perception.hands import HandSettings, detect_hands

    paths = ensure_bundles(data, seeds, frames)
    print(f"\nsynthetic, seeds 0-{seeds - 1}, {frames} frames 640x480: hand box IoU >= 0.5 where the hand is "
          "half in view")
    print(f"{'task':<11} {'detector':<8} {'frames':>6} {'rate':>6} {'IoU med':>8}  boxes made by")
    for task in TASKS:
        for det in DETECTORS:
            rows = []
            for seed in range(seeds):
                b = open_bundle(paths[(task, seed)])
                dets, _ = detect_hands(b, HandSettings(detector=det, keep_masks=False))
                rows.append(synthetic_scores(b, dets))
                b.close()
            n = sum(r["n"] for r in rows)
            rate = sum(r["rate"] * r["n"] for r in rows) / max(n, 1)
            src: dict[str, int] = {}
            for r in rows:
                for k, v in r["sources"].items():
                    src[k] = src.get(k, 0) + v
            med = statistics.median(r["iou_med"] for r in rows)
            print(f"{task:<11} {det:<8} {n:>6} {rate:>6.3f} {med:>8.2f}  "
                  + ", ".join(f"{k} {v}" for k, v in sorted(src.items())), flush=True)


def video_bundle(video: Path, folder: Path) -> Path:
    """A colour-only bundle around a real video (linked, not copied): 30 fps, a nominal K (no intrinsics)."""
    import av

    with av.open(str(video)) as c:
        s = c.streams.video[0]
        w, h = s.codec_context.width, s.codec_context.height
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "color.mp4").symlink_to(video.resolve())
    f = float(max(w, h))
    (folder / "meta.json").write_text(json.dumps({
        "fps": 30, "width": w, "height": h, "K": [[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], "depth_scale": 0.001,
        "T_world_camera": np.eye(4).tolist(), "object_prompt": "yellow toy duck"}))
    return folder


def contact_sheet(bundle, dets, path: Path, n: int = 12, cols: int = 4, width: int = 400) -> Path:
    """A JPEG of ``n`` evenly spaced frames with each detection's box (colour: its detector) and keypoints."""
    colours = {"learned": (0, 200, 255), "fused": (0, 255, 0), "builtin": (255, 200, 0)}
    idx = np.linspace(0, len(bundle) - 1, n).round().astype(int)
    tiles = []
    for i in idx:
        im = np.ascontiguousarray(bundle.color(int(i)))
        d = dets[i]
        s = width / im.shape[1]
        im = cv2.resize(im, (width, int(round(im.shape[0] * s))), interpolation=cv2.INTER_AREA)
        if d is not None:
            c = colours.get(str(d.detector), (255, 0, 255))
            b = np.round(d.box * s).astype(int)
            cv2.rectangle(im, (int(b[0]), int(b[1])), (int(b[2]) - 1, int(b[3]) - 1), c, 2)
            if d.keypoints is not None:
                kp = np.round(d.keypoints * s).astype(int)
                for a, e in BONES:
                    cv2.line(im, tuple(map(int, kp[a])), tuple(map(int, kp[e])), (255, 255, 255), 1, cv2.LINE_AA)
                for p in kp:
                    cv2.circle(im, tuple(map(int, p)), 2, (255, 0, 80), -1, cv2.LINE_AA)
            label = f"{i} {d.detector} {d.handedness or ''} {d.score:.2f}"
        else:
            label = f"{i} no hand"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        cv2.rectangle(im, (0, 0), (tw + 12, th + 12), (0, 0, 0), -1)
        cv2.putText(im, label, (6, th + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    rows = [np.hstack(tiles[r:r + cols]) for r in range(0, len(tiles), cols)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
    return path


def _bench_real_video(out: Path) -> None:
    from studio.io import open_bundle
    from studio.perception.hands import HandSettings, detect_hands

    video = DATA / "dex-retargeting-hand" / "human_hand_video.mp4"
    if not video.is_file():
        print(f"\nreal video: {video} not found, skipped")
        return
    with tempfile.TemporaryDirectory(prefix="studio-bench-hands-") as tmp:
        b = open_bundle(video_bundle(video, Path(tmp) / "dex"))
        print(f"\nreal video ({video.name}, {len(b)} frames {b.meta.width}x{b.meta.height}, a hand in every frame)")
        learned = None
        for det in ("auto", "builtin"):
            t0 = time.perf_counter()
            dets, warns = detect_hands(b, HandSettings(detector=det, keep_masks=False))
            dt = time.perf_counter() - t0
            found = [d for d in dets if d is not None]
            holds = [d for d in found if d.keypoints is not None and np.all(
                (d.keypoints >= d.box[:2] - 0.5) & (d.keypoints <= d.box[2:] + 0.5))]
            agree = "" if learned is None else ", IoU >= 0.5 with the learned box in {}/{}".format(
                sum(_iou(None if d is None else d.box, None if e is None else e.box) >= 0.5
                    for d, e in zip(dets, learned, strict=True)), len(dets))
            print(f"  {det:<8} found in {len(found)}/{len(dets)} frames ({len(found) / len(dets):.3f}), boxes "
                  f"holding all 21 keypoints {len(holds)}/{len(found)}{agree}, {len(dets) / dt:.0f} frames/s"
                  + (f"; warnings: {' | '.join(warns)}" if warns else ""))
            if det == "auto":
                learned = dets
                print(f"  contact sheet: {contact_sheet(b, dets, out / 'hands-real-video.jpg')}")
        b.close()


def _visp_bundle(folder: Path) -> Path | None:
    """The ViSP sequence as a bundle (PNG colour, uint16 mm depth) in ``folder``; None when it is absent."""
    from studio.bench.tags import visp_sequence

    try:
        seq = visp_sequence(DATA)
    except Exception:   # noqa: BLE001 - absent or unreadable: the figure is skipped
        return None
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir()
    for k, (_, rgb, depth) in enumerate(seq["frames"]):
        cv2.imwrite(str(folder / "color" / f"{k:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        d = np.nan_to_num(depth * 1000.0, nan=0.0).clip(0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{k:06d}.png"), d)
    h, w = seq["frames"][0][1].shape[:2]
    (folder / "meta.json").write_text(json.dumps({"fps": 30, "width": w, "height": h, "K": seq["K"].tolist(),
                                                  "depth_scale": 0.001, "T_world_camera": np.eye(4).tolist(),
                                                  "object_prompt": "object"}))
    return folder


def _bench_visp() -> None:
    from studio.io import open_bundle
    from studio.perception.hands import HandSettings, detect_hands

    with tempfile.TemporaryDirectory(prefix="studio-bench-visp-") as tmp:
        p = _visp_bundle(Path(tmp) / "visp")
        if p is None:
            print("\nViSP RGB-D: data not found, skipped")
            return
        b = open_bundle(p)
        counts = {}
        for det in DETECTORS:
            dets, _ = detect_hands(b, HandSettings(detector=det, keep_masks=False))
            counts[det] = sum(d is not None for d in dets)
        print(f"\nViSP RGB-D ({len(b)} frames, no hand; target 0): frames with a hand "
              + ", ".join(f"{k} {v}" for k, v in counts.items()))
        b.close()


def _bench_speed(frames: int, data: Path, repeats: int) -> None:
    from studio.bench.perception import _timed, ensure_bundle
    from studio.io import open_bundle
    from studio.perception.hands.learned.landmarks import crop, rect_from_box
    from studio.perception.hands.learned.models import find_models
    from studio.perception.hands.learned.palm import palm_input
    from studio.perception.hands.learned.runtime import TfliteModel
    from studio.pipeline import StageCache, extract, start_workers
    from studio.settings import PerceptionSettings

    start_workers(wait=True)
    path = ensure_bundle(data / f"pick_place_0_{frames}", "pick_place", 0, frames)
    print(f"\nspeed: whole extract() at 640x480 ({path.name}, cached frames, worker process up; median of "
          f"{repeats}), load {os.getloadavg()[0]:.1f}")
    for det in ("builtin", "learned", "auto"):
        st = PerceptionSettings()
        st = st.model_copy(update={"hands": st.hands.model_copy(update={"detector": det})})
        runs = []
        for _ in range(repeats):
            b = open_bundle(path)
            b.write_frame_cache()
            runs.append(_timed(lambda b=b, st=st: extract(b, st, cache=StageCache())))
            b.close()
        wall, cpu = sorted(runs)[len(runs) // 2]
        print(f"  {det:<8} {frames / wall:6.1f} frames/s wall ({1000 * wall / frames:.1f} ms/frame), CPU "
              f"{1000 * cpu / frames:.1f} ms/frame (both processes; {frames / cpu:.0f} frames/s on an idle core)",
              flush=True)
    files = find_models()
    rgb = open_bundle(path).color(frames // 2)
    for name, model, x in (("palm", TfliteModel(files.palm), palm_input(rgb)[0]),
                           ("landmarks", TfliteModel(files.landmarks),
                            crop(rgb, rect_from_box(np.array([200.0, 150.0, 360.0, 310.0]))))):
        ts = []
        for _ in range(40):
            t0 = time.perf_counter()
            model(x[None])
            ts.append(time.perf_counter() - t0)
        print(f"  {name} model: {1000 * statistics.median(ts[5:]):.1f} ms per call (median of 35, one thread)")


def bench_hands(seeds: int = 5, frames: int = 150, data: str | Path = "out/bench", out: str | Path = "out/bench",
                repeats: int = 3) -> None:
    """Print every figure of the module docstring; the contact sheet goes to ``out``."""
    data, out = Path(data), Path(out)
    print(f"studio bench hands; load average {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} "
          f"{os.getloadavg()[2]:.1f} (2 cores)")
    _bench_real_video(out)
    _bench_visp()
    _bench_synthetic(seeds, frames, data)
    _bench_speed(frames, data, repeats)
    print(f"\nload average after: {os.getloadavg()[0]:.1f}")
