"""``studio bench handpose``: the hand's keypoints lifted to 3D and the gripper read from them, on synthetic
demonstrations, against their ground truth.

Keypoints: ``truth`` = the synthetic hand's true landmarks (``ground_truth.json``) with Gaussian pixel
noise of ``noise_px`` (a landmark detector's error; the synthetic hand is a simplified model a learned
detector may not fire on), given in frames where at least half the landmarks are in view (the rule of
issue 11's box target; a hand hidden behind a lid gives no keypoints), or ``detector`` = the extraction's hand detector's own keypoints. Either way the
depth is the bundle's noisy depth, so lifting, the measured/inferred decision and the gripper mapping
are what is measured. Prints per bundle and the medians; seeds default to ones no setting was tuned on.

Then the trajectory's grasp point (:mod:`studio.perception.trajectory.hand_point`): the whole extraction
with the default settings (the ``auto`` hand detector) on the same bundles and on ``wide_demos`` test
demonstrations of the wide distribution (seeds 2000.., :func:`benchmarks.wide.demo_list`; rendered into
its cache when missing), each also with ``trajectory.hand_keypoints`` off (the detector's point: the figure
before) and with ``keypoint_agree_m`` 0 (the keypoints' point wherever trusted), sharing the detectors'
results. Printed: grasp-point RMS inside the true contact windows per
bundle, per task and per named condition, worst first, and where the points came from.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from studio.evaluate import handpose_errors
from studio.perception.handpose.stage import HandPoseSettings, hand_poses

TUNING_SEEDS = (0, 1, 2, 3, 4)        # looked at while writing the module; never the default here
TEST_SEEDS = (20, 21, 22, 23, 24)


def _bundle(task: str, seed: int, frames: int, data: Path) -> Path:
    from studio.synth import generate

    out = data / f"handpose-{task}-{seed}-{frames}"
    gt = out / "ground_truth.json"
    if not gt.exists() or '"hand_keypoints_px"' not in gt.read_text():     # made before the landmarks were written
        generate(task, out, seed=seed, frames=frames)
    return out


def keypoints_for(bundle, gt: dict, source: str, noise_px: float, rng: np.random.Generator):
    """Per frame (21, 2) px keypoints and handedness: the truth with noise, or the hand detector's."""
    if source == "truth":
        kps, hands = [], []
        for k in range(gt["frames"]):
            uv = np.asarray(gt["hand_keypoints_px"][k], float)
            seen = gt["hand_box"][k] is not None and np.mean(gt["hand_keypoints_visible"][k]) >= 0.5
            kps.append(uv + rng.normal(0.0, noise_px, uv.shape) if seen else None)
            hands.append("right" if seen else None)
        return kps, hands
    from studio.perception.hands import detect_hands
    from studio.settings import PerceptionSettings

    dets, _ = detect_hands(bundle, PerceptionSettings().hands)
    return ([None if d is None or d.keypoints is None else np.asarray(d.keypoints, float) for d in dets],
            [None if d is None else d.handedness for d in dets])


def bench_handpose(seeds=TEST_SEEDS, tasks=("pick_place", "box_open"), frames: int = 150, data: str = "out/bench",
                   source: str = "truth", noise_px: float = 3.0) -> list[dict]:
    """Run the benchmark (module docstring); returns the per-bundle rows it printed."""
    from studio.io import open_bundle

    root = Path(data)
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    keys = ("keypoint_px_error_median", "keypoint_error_measured_median_m", "keypoint_error_inferred_median_m",
            "keypoints_measured_fraction", "grasp_point_rms_keypoints_m", "closing_axis_error_median_deg",
            "pinch_axis_error_median_deg", "approach_axis_error_median_deg")
    print(f"keypoints: {source}" + (f" + {noise_px:g} px noise" if source == "truth" else "") +
          f"; {frames} frames; seeds {list(seeds)}")
    print(f"{'bundle':<18} {'kp px':>6} {'meas mm':>8} {'inf mm':>7} {'meas %':>6} {'grasp RMS mm':>12} "
          f"{'closing deg':>11} {'pinch deg':>9} {'approach deg':>12} {'ms/frame':>8}  grasp types in contact")
    for task in tasks:
        for seed in seeds:
            path = _bundle(task, seed, frames, root)
            b = open_bundle(path)
            gt = b.ground_truth()
            kps, handed = keypoints_for(b, gt, source, noise_px, np.random.default_rng(1000 + seed))
            t0 = time.perf_counter()
            hp = hand_poses(kps, handed, b.depth_view if b.has_depth else None, b.meta.K, b.meta.T_world_camera,
                            HandPoseSettings())
            ms = 1000 * (time.perf_counter() - t0) / len(b)
            err = handpose_errors(hp.to_json(), gt)
            inside = [k for s, e in gt["contact_windows"] for k in range(s, e + 1)]
            types = [hp.gripper[k].grasp for k in inside if hp.gripper[k] is not None]
            row = {"task": task, "seed": seed, "ms_per_frame": ms, **{k: err[k] for k in keys},
                   "types": {t: types.count(t) for t in sorted(set(types))}}
            rows.append(row)
            print(f"{task + ' ' + str(seed):<18} {_f(row[keys[0]])} {_f(row[keys[1]], 1000, 8)} "
                  f"{_f(row[keys[2]], 1000, 7)} {_f(row[keys[3]], 100)} {_f(row[keys[4]], 1000, 12)} "
                  f"{_f(row[keys[5]], 1, 11)} {_f(row[keys[6]], 1, 9)} {_f(row[keys[7]], 1, 12)} {ms:8.2f}  {row['types']}")
    for task in tasks:
        sub = [r for r in rows if r["task"] == task]
        print(f"{task}: grasp RMS median {_f(_med(sub, keys[4]), 1000)} mm, closing axis median of medians "
              f"{_f(_med(sub, keys[5]), 1)} deg, pinch axis {_f(_med(sub, keys[6]), 1)} deg")
    print(f"all: grasp RMS median {_f(_med(rows, keys[4]), 1000)} mm (max {_f(_max(rows, keys[4]), 1000)}), "
          f"closing axis {_f(_med(rows, keys[5]), 1)} deg (max {_f(_max(rows, keys[5]), 1)}), "
          f"{_f(float(np.median([r['ms_per_frame'] for r in rows])), 1)} ms/frame")
    return rows


SOURCE_SHORT = {"keypoints": "kp", "detector (agrees)": "agree", "detector+offset": "det+off", "detector": "det",
                "none": "none"}


def trajectory_row(path: Path, task: str) -> dict:
    """One bundle's trajectory figures: RMS (m) inside the true windows with the keypoints' point and with the
    detector's, the points' sources there, the wide conditions, CPU seconds."""
    from benchmarks.wide import expected_windows
    from studio.evaluate import evaluate
    from studio.io import open_bundle
    from studio.pipeline import StageCache, extract
    from studio.settings import PerceptionSettings

    b = open_bundle(path)
    try:
        gt = b.ground_truth()
        if gt is None:
            from studio.errors import StudioError

            raise StudioError(f"{path}: no ground_truth.json; the handpose bench needs synthetic demonstrations "
                              "(delete the folder to have it rendered again)")
        truth = {**gt, "contact_windows": expected_windows(gt)}
        cache, c0 = StageCache(), time.process_time()
        on = extract(b, PerceptionSettings(), cache=cache, frame_cache=False)
        cpu = time.process_time() - c0
        off = extract(b, PerceptionSettings.model_validate({"trajectory": {"hand_keypoints": False}}), cache=cache,
                      frame_cache=False)
        kp_only = extract(b, PerceptionSettings.model_validate({"trajectory": {"keypoint_agree_m": 0.0}}),
                          cache=cache, frame_cache=False)
        src = (on.signals.get("grasp_point") or {}).get("source")
        inside = [k for s, e in truth["contact_windows"] for k in range(s, e + 1)]
        used = [src[k] for k in inside] if src else ["det"] * len(inside)
        conds = (gt.get("conditions") or {}).get("names") or []
        return {"task": task, "seed": gt.get("seed"), "bundle": path.name, "conditions": conds, "cpu_s": cpu,
                "rms_m": evaluate(on.to_json(), truth)["trajectory_rms_m"],
                "rms_detector_m": evaluate(off.to_json(), truth)["trajectory_rms_m"],
                "rms_keypoints_only_m": evaluate(kp_only.to_json(), truth)["trajectory_rms_m"],
                "sources": {SOURCE_SHORT.get(u, u): used.count(u) for u in dict.fromkeys(used)}}
    finally:
        b.close()


def _group_line(name: str, rows: list[dict]) -> tuple[float, str]:
    on, off, kp = ([r[key] for r in rows if r[key] is not None]
                   for key in ("rms_m", "rms_detector_m", "rms_keypoints_only_m"))
    med = float(np.median(on)) if on else float("nan")
    return med, (f"{name:<22} {len(rows):>5} {1000 * med:>9.1f} {_f(_rms(on), 1000, 9)} {_f(_max0(on), 1000, 8)}"
                 f" {_f(float(np.median(kp)) if kp else None, 1000, 12)}"
                 f" {_f(float(np.median(off)) if off else None, 1000, 12)} {_f(_rms(off), 1000, 9)}")


def print_trajectory(title: str, rows: list[dict], groups: dict[str, list[dict]]) -> None:
    """Per bundle, then per group (task or condition) worst first (by the median bundle's RMS)."""
    print(f"\n{title}: grasp-point RMS inside the true contact windows (mm)")
    print(f"{'bundle':<40} {'default':>9} {'kp only':>9} {'detector':>9}  points used by the default (kp = "
          "keypoints, agree = detector agreeing with them, det+off = detector + carried offset, det = detector)")
    for r in sorted(rows, key=lambda r: -(r["rms_m"] or 0.0)):
        print(f"{r['bundle']:<40} {_f(r['rms_m'], 1000, 9)} {_f(r['rms_keypoints_only_m'], 1000, 9)} "
              f"{_f(r['rms_detector_m'], 1000, 9)}  {r['sources']}")
    print(f"{'group':<22} {'demos':>5} {'median':>9} {'RMS':>9} {'worst':>8} {'kp-only med':>12} {'det median':>12} "
          f"{'det RMS':>9}")
    lines = [_group_line("all", rows)] + sorted((_group_line(g, rs) for g, rs in groups.items()),
                                                key=lambda t: -t[0] if np.isfinite(t[0]) else 0.0)
    for _, line in lines:
        print(line)
    cpu = [r["cpu_s"] for r in rows]
    print(f"extraction CPU s per bundle: median {np.median(cpu):.1f}, load average {os.getloadavg()[0]:.1f}")


def bench_trajectory(seeds=TEST_SEEDS, tasks=("pick_place", "box_open"), frames: int = 150, data: str = "out/bench",
                     wide_demos: int = 20) -> dict[str, list[dict]]:
    """The trajectory part of the benchmark (module docstring); returns the rows per set."""
    root = Path(data)
    default = [trajectory_row(_bundle(t, s, frames, root), t) for t in tasks for s in seeds]
    print_trajectory(f"default distribution, seeds {list(seeds)}", default,
                     {t: [r for r in default if r["task"] == t] for t in tasks})
    out = {"default": default}
    if wide_demos > 0:
        from benchmarks.wide import demo_list, ensure_rendered

        jobs = demo_list(wide_demos)
        paths = ensure_rendered(jobs)
        wide = [trajectory_row(paths[j], j[0]) for j in jobs]
        wide = [r for r in wide if r["rms_m"] is not None or r["rms_detector_m"] is not None]
        names = sorted({c for r in wide for c in r["conditions"]} | {r["task"] for r in wide})
        print_trajectory(f"wide distribution, {len(jobs)} test demos from seed {jobs[0][1]} (grasps only: a push "
                         "or a pass has no true window)", wide,
                         {c: [r for r in wide if c in r["conditions"] or c == r["task"]] for c in names})
        out["wide"] = wide
    return out


def _rms(v):
    return float(np.sqrt(np.mean(np.square(v)))) if v else None


def _max0(v):
    return float(np.max(v)) if v else None


def _med(rows, key):
    v = [r[key] for r in rows if r[key] is not None]
    return float(np.median(v)) if v else None


def _max(rows, key):
    v = [r[key] for r in rows if r[key] is not None]
    return float(np.max(v)) if v else None


def _f(x, scale: float = 1.0, width: int = 6) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:{width}.1f}"
