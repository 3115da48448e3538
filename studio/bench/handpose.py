"""``studio bench handpose``: the hand's keypoints lifted to 3D and the gripper read from them, on synthetic
demonstrations, against their ground truth.

Keypoints: ``truth`` = the synthetic hand's true landmarks (``ground_truth.json``) with Gaussian pixel
noise of ``noise_px`` (a landmark detector's error; the synthetic hand is a simplified model a learned
detector may not fire on), given in frames where at least half the landmarks are in view (the rule of
issue 11's box target; a hand hidden behind a lid gives no keypoints), or ``detector`` = the extraction's hand detector's own keypoints. Either way the
depth is the bundle's noisy depth, so lifting, the measured/inferred decision and the gripper mapping
are what is measured. Prints per bundle and the medians; seeds default to ones no setting was tuned on.
"""

from __future__ import annotations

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


def _med(rows, key):
    v = [r[key] for r in rows if r[key] is not None]
    return float(np.median(v)) if v else None


def _max(rows, key):
    v = [r[key] for r in rows if r[key] is not None]
    return float(np.max(v)) if v else None


def _f(x, scale: float = 1.0, width: int = 6) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:{width}.1f}"
