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
- speed: whole :func:`studio.pipeline.extract` at 640x480 (cached frames, worker process up, the median of
  ``--repeats`` runs) per detector and landmark model, on the synthetic RGB-D demonstration and on the real
  video scaled into 640x480 (a tracked hand): CPU ms/frame of both processes (what the load barely
  changes) and wall frames/s with the load average before and after; each model's CPU and wall ms per
  call with one and two interpreter threads.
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
    keep = [k for k in range(len(dets)) if gt["hand_box"][k] is not None and half_in_view(gt, k)]
    ious = [_iou(None if dets[k] is None else dets[k].box, gt["hand_box"][k]) for k in keep]
    vis = gt.get("hand_keypoints_visible") or [None] * len(dets)
    # misses where fewer than 11 landmarks are visible (inside the image but covered, e.g. by the lid)
    hidden = sum(1 for k, v in zip(keep, ious, strict=True) if v < 0.5 and vis[k] is not None and sum(vis[k]) < 11)
    seen = [v for k, v in zip(keep, ious, strict=True) if vis[k] is None or sum(vis[k]) >= 11]
    src: dict[str, int] = {}
    for d in dets:
        key = "none" if d is None else str(d.detector)
        src[key] = src.get(key, 0) + 1
    a = np.array(ious)
    return {"n": len(a), "hidden_misses": hidden, "n_seen": len(seen),
            "rate_seen": float(np.mean(np.array(seen) >= 0.5)) if seen else float("nan"), "rate": float(np.mean(a >= 0.5)) if len(a) else float("nan"),
            "iou_med": float(np.median(a)) if len(a) else float("nan"), "sources": src}


def _bench_synthetic(seeds: int, frames: int, data: Path) -> None:
    from benchmarks.perception import ensure_bundles
    from studio.io import open_bundle
    from studio.perception.hands import HandSettings, detect_hands

    paths = ensure_bundles(data, seeds, frames)
    print(f"\nsynthetic, seeds 0-{seeds - 1}, {frames} frames 640x480: hand box IoU >= 0.5 where the hand is "
          "half in view")
    print("(hidden: misses where fewer than 11 of the 21 landmarks are visible, i.e. the hand is covered, e.g. "
          "by the lid, or by itself; seen / rate: the frames with >= 11 landmarks visible and the rate there)")
    print(f"{'task':<11} {'detector':<8} {'frames':>6} {'rate':>6} {'IoU med':>8} {'hidden':>6} {'seen':>6} "
          f"{'rate':>6}  boxes made by")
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
            hidden = sum(r["hidden_misses"] for r in rows)
            n_seen = sum(r["n_seen"] for r in rows)
            rate_seen = sum(r["rate_seen"] * r["n_seen"] for r in rows if r["n_seen"]) / max(n_seen, 1)
            print(f"{task:<11} {det:<8} {n:>6} {rate:>6.3f} {med:>8.2f} {hidden:>6} {n_seen:>6} {rate_seen:>6.3f}  "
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
    from benchmarks.tags import visp_sequence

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


def video_bundle_640(video: Path, folder: Path, frames: int = 300) -> Path:
    """The first ``frames`` frames of a real video scaled (and letterboxed) into 640x480, colour only: the
    speed target's image size with a real, tracked hand. Written into ``folder`` (a few hundred kB)."""
    import av

    folder.mkdir(parents=True, exist_ok=True)
    if (folder / "meta.json").is_file():
        return folder
    with av.open(str(folder / "color.mp4"), "w") as o, av.open(str(video)) as c:
        s = o.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt, s.options = 640, 480, "yuv420p", {"crf": "18"}
        for k, f in enumerate(c.decode(video=0)):
            if k >= frames:
                break
            im = f.to_ndarray(format="rgb24")
            r = cv2.resize(im, (640, int(round(im.shape[0] * 640 / im.shape[1]))), interpolation=cv2.INTER_AREA)
            can = np.zeros((480, 640, 3), np.uint8)
            y0 = (480 - r.shape[0]) // 2
            can[y0:y0 + r.shape[0]] = r[:480]
            for p in s.encode(av.VideoFrame.from_ndarray(can, format="rgb24")):
                o.mux(p)
        for p in s.encode():
            o.mux(p)
    (folder / "meta.json").write_text(json.dumps({
        "fps": 30, "width": 640, "height": 480, "K": [[640.0, 0, 320], [0, 640.0, 240], [0, 0, 1]],
        "depth_scale": 0.001, "T_world_camera": np.eye(4).tolist(), "object_prompt": "yellow toy duck"}))
    return folder


#: (bundle label, detector, landmark model) rows of the speed figure
SPEED_ROWS = (("synthetic", "builtin", "lite"), ("synthetic", "auto", "lite"), ("synthetic", "auto", "full"),
              ("real", "learned", "lite"), ("real", "learned", "full"))


def _speed_row(path: Path, det: str, variant: str, repeats: int) -> tuple[float, float, float, float]:
    """(wall s, CPU s of both processes, load before, load after) of the median ``extract()`` run."""
    from benchmarks.perception import _timed
    from studio.io import open_bundle
    from studio.pipeline import StageCache, extract
    from studio.settings import PerceptionSettings

    st = PerceptionSettings()
    st = st.model_copy(update={"hands": st.hands.model_copy(update={"detector": det, "landmark_model": variant})})
    runs = []
    for _ in range(repeats):
        b = open_bundle(path)
        b.write_frame_cache()
        l0 = os.getloadavg()[0]
        wall, cpu = _timed(lambda b=b, st=st: extract(b, st, cache=StageCache()))
        runs.append((wall, cpu, l0, os.getloadavg()[0]))
        b.close()
    return sorted(runs)[len(runs) // 2]


def _bench_speed(frames: int, data: Path, repeats: int) -> None:
    """Whole ``extract()`` at 640x480: CPU ms/frame (load-proof) and wall frames/s (with the load beside)."""
    from benchmarks.perception import ensure_bundle
    from studio.io import open_bundle
    from studio.pipeline import start_workers

    start_workers(wait=True)
    paths = {"synthetic": ensure_bundle(data / f"pick_place_0_{frames}", "pick_place", 0, frames)}
    video = DATA / "dex-retargeting-hand" / "human_hand_video.mp4"
    if video.is_file():
        paths["real"] = video_bundle_640(video, data / "dex-hand-640x480")
    print(f"\nspeed: whole extract() at 640x480, cached frames, worker process up, median of {repeats} runs. "
          "synthetic = pick_place seed 0 (RGB-D); real = the dex hand video scaled into 640x480 (300 frames, "
          "RGB only, a tracked hand). CPU = both processes' CPU seconds per frame (the load does not inflate "
          "it much); 'one core' = 1000 / CPU ms; wall frames/s only mean something at a load below 2")
    for label, det, variant in SPEED_ROWS:
        if label not in paths:
            print(f"  {label}: data not found, skipped")
            continue
        n = len(open_bundle(paths[label]))
        wall, cpu, l0, l1 = _speed_row(paths[label], det, variant, repeats)
        print(f"  {label:<9} {det:<8} {variant:<4} CPU {1000 * cpu / n:5.1f} ms/frame ({n / cpu:4.0f} frames/s on one "
              f"core), wall {n / wall:5.1f} frames/s at load {l0:.1f}-{l1:.1f}", flush=True)
    _bench_models(open_bundle(paths["synthetic"]).color(frames // 2))


def _bench_models(rgb: np.ndarray) -> None:
    """Each model's CPU and wall ms per call, one interpreter thread and two."""
    from studio.perception.hands.learned.landmarks import crop, rect_from_box
    from studio.perception.hands.learned.models import find_models
    from studio.perception.hands.learned.palm import palm_input
    from studio.perception.hands.learned.runtime import TfliteModel

    full, lite = find_models(variant="full"), find_models(variant="lite")
    x_lm = crop(rgb, rect_from_box(np.array([200.0, 150.0, 360.0, 310.0])))
    for name, path, x in (("palm", full.palm, palm_input(rgb)[0]), ("landmarks full", full.landmarks, x_lm),
                          ("landmarks lite", lite.landmarks, x_lm)):
        for threads in (1, 2):
            model = TfliteModel(path, num_threads=threads)
            ws, cs = [], []
            for _ in range(40):
                t0, c0 = time.perf_counter(), time.process_time()
                model(x[None])
                ws.append(time.perf_counter() - t0)
                cs.append(time.process_time() - c0)
            print(f"  {name:<14} {threads} thread(s): CPU {1000 * statistics.median(cs[5:]):5.1f} ms, wall "
                  f"{1000 * statistics.median(ws[5:]):5.1f} ms per call (median of 35; load "
                  f"{os.getloadavg()[0]:.1f})")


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


# --------------------------------------------------------------------------------------------------
# the hand detector alone on the wide distribution (``studio bench hands --wide``)
# --------------------------------------------------------------------------------------------------

def idle_hand_pixel(gt: dict) -> np.ndarray | None:
    """[u, v] pixels of the idle hand's resting place (its ``scene.idle_hand.xy`` on the table), or None."""
    idle = (gt.get("scene") or {}).get("idle_hand")
    if not idle:
        return None
    p_world = np.array([idle["xy"][0], idle["xy"][1], gt["table_height"], 1.0])
    T_camera_world = np.linalg.inv(np.asarray(gt["T_world_camera"], float))
    p = (T_camera_world @ p_world)[:3]
    if p[2] <= 0:
        return None
    uv = np.asarray(gt["K"], float) @ (p / p[2])
    return uv[:2]


def wide_scores(bundle, dets) -> dict:
    """:func:`synthetic_scores` plus, where an idle hand lies on the table, how many detections box it
    (the box holds its resting pixel and not the true hand's box centre) instead of the manipulating hand."""
    gt = bundle.ground_truth()
    out = synthetic_scores(bundle, dets)
    uv = idle_hand_pixel(gt)
    on_idle = 0
    if uv is not None:
        for d, t in zip(dets, gt["hand_box"], strict=True):
            if d is None:
                continue
            holds_idle = d.box[0] <= uv[0] <= d.box[2] and d.box[1] <= uv[1] <= d.box[3]
            if holds_idle and _iou(d.box, t) < 0.5:
                on_idle += 1
    out["on_idle"] = on_idle if uv is not None else None
    return out


def _wide_row(path: Path, detector: str, patch: dict | None = None) -> dict:
    from studio.io import open_bundle
    from studio.perception.hands import HandSettings, detect_hands
    from studio.synth.conditions import Conditions

    b = open_bundle(path)
    try:
        c0, t0 = time.process_time(), time.perf_counter()
        st = HandSettings(**{"detector": detector, "keep_masks": False, **(patch or {})})
        dets, warns = detect_hands(b, st)
        cpu = time.process_time() - c0
        row = wide_scores(b, dets)
        gt = b.ground_truth()
        row.update(task=gt["task"], seed=gt["seed"], conditions=Conditions.from_json(gt["conditions"]).names(),
                   cpu_s=cpu, wall_s=time.perf_counter() - t0, warnings=warns)
    finally:
        b.close()
    return row


def bench_hands_wide(demos: int = 60, tuning: bool = False, detector: str = "auto",
                     seeds: list[tuple[str, int]] | None = None, out_json: str | Path | None = None,
                     patch: dict | None = None) -> list[dict]:
    """The hand detector alone on the wide demonstrations of ``studio bench perception --wide`` (the same
    cached renders, 90 frames 480x360; ``tuning``: seeds 1000.., else the test seeds 2000..; ``seeds``:
    these (task, seed) instead): per demonstration the share of frames with hand box IoU >= 0.5 where the
    hand is half in view, the median IoU, the boxes on the idle hand; then per condition (the median of the
    demonstrations' medians, and the frame-weighted rate), worst first. ``patch``: HandSettings fields
    to change (for trying a rule on tuning seeds)."""
    from benchmarks.wide import demo_list, ensure_rendered

    jobs = seeds if seeds is not None else demo_list(demos, tuning)
    paths = ensure_rendered(jobs)
    split = "given" if seeds is not None else ("tuning" if tuning else "test")
    print(f"studio bench hands --wide: detector {detector} {patch or ''}, {len(jobs)} wide {split} demonstrations; load average "
          f"{os.getloadavg()[0]:.1f} (2 cores)")
    print(f"{'task':<10} {'seed':>5} {'frames':>6} {'rate':>6} {'IoU med':>7} {'on idle':>7} {'CPU s':>6}  boxes made by;"
          " conditions")
    rows = []
    for job in jobs:
        r = _wide_row(paths[job], detector, patch)
        rows.append(r)
        idle = "-" if r["on_idle"] is None else str(r["on_idle"])
        print(f"{r['task']:<10} {r['seed']:>5} {r['n']:>6} {r['rate']:>6.3f} {r['iou_med']:>7.2f} {idle:>7} "
              f"{r['cpu_s']:>6.1f}  " + ", ".join(f"{k} {v}" for k, v in sorted(r["sources"].items()))
              + "; " + " ".join(r["conditions"]), flush=True)
    print_wide_conditions(rows)
    if out_json is not None:
        Path(out_json).parent.mkdir(parents=True, exist_ok=True)
        Path(out_json).write_text(json.dumps(rows, indent=1, default=float))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return rows


def wide_conditions(rows: list[dict]) -> list[dict]:
    """Per condition (and ``all``): demos, frame-weighted IoU >= 0.5 rate, median of the demos' median IoU,
    demos whose median IoU is below 0.5; worst (lowest median IoU) first after ``all``."""
    names = ["all"] + sorted({n for r in rows for n in r["conditions"]})
    out = []
    for name in names:
        rs = [r for r in rows if name == "all" or name in r["conditions"]]
        n = sum(r["n"] for r in rs)
        out.append({"condition": name, "demos": len(rs),
                    "rate": sum(r["rate"] * r["n"] for r in rs if r["n"]) / max(n, 1),
                    "iou_med": float(np.median([r["iou_med"] for r in rs if r["n"]])) if n else float("nan"),
                    "bad_demos": sum(r["iou_med"] < 0.5 for r in rs if r["n"])})
    head, rest = out[0], out[1:]
    rest.sort(key=lambda c: (c["iou_med"], c["rate"]))
    return [head] + rest


def print_wide_conditions(rows: list[dict]) -> None:
    print(f"\n{'condition':<18} {'demos':>5} {'rate':>6} {'IoU med':>7} {'demos IoU<0.5':>13}")
    for c in wide_conditions(rows):
        print(f"{c['condition']:<18} {c['demos']:>5} {c['rate']:>6.3f} {c['iou_med']:>7.2f} {c['bad_demos']:>13}")
