"""Compare an extraction with a synthetic bundle's ground truth.

Errors: contact window ends in frames (signed, detected minus true), trajectory RMS in metres inside the
true contact windows, box IoU, tag detection rate and pose errors (rad, m).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from studio.transforms import rotation_angle


def box_iou(a, b) -> float:
    """:func:`studio.geometry.boxes.box_iou`, but NaN when either box is missing: a frame without a box is
    left out of the IoU statistics (counted by the detection rates instead)."""
    from studio.geometry.boxes import box_iou as iou

    return float("nan") if a is None or b is None else iou(a, b)


def match_windows(found: list[list[int]], truth: list[list[int]]) -> list[tuple[list[int], list[int] | None]]:
    """Each true window with the detected window overlapping it most (or None)."""
    out = []
    for t in truth:
        best, best_ov = None, 0
        for f in found:
            ov = min(f[1], t[1]) - max(f[0], t[0]) + 1
            if ov > best_ov:
                best, best_ov = f, ov
        out.append((t, best))
    return out


def evaluate(result: dict[str, Any], gt: dict[str, Any]) -> dict[str, Any]:
    """Metrics of ``result`` (``Extraction.to_json()``) against ``gt`` (``ground_truth.json``)."""
    n = gt["frames"]
    out: dict[str, Any] = {"task": gt.get("task"), "seed": gt.get("seed")}
    pairs = match_windows(result["contact_windows"], gt["contact_windows"])
    starts = [f[0] - t[0] for t, f in pairs if f is not None]
    ends = [f[1] - t[1] for t, f in pairs if f is not None]
    out["windows_true"] = len(gt["contact_windows"])
    out["windows_found"] = len(result["contact_windows"])
    out["windows_missed"] = sum(f is None for _, f in pairs)
    out["window_start_errors"] = starts
    out["window_end_errors"] = ends
    # trajectory inside the true contact windows
    traj = {k: np.array(p) for k, p in zip(result["trajectory"]["frames"], result["trajectory"]["world"], strict=True)}
    inside = [k for s, e in gt["contact_windows"] for k in range(s, e + 1)]
    if gt.get("tongs") and result.get("tongs"):      # the tongs' tool-centre point is the grasp point
        truth = [np.array(T)[:3, 3] for T in gt["tongs"]["T_world_tcp"]]
        out["trajectory_reference"] = "tongs tool-centre point"
    else:
        truth = [np.array(p) for p in gt["grasp_point_world"]]
        out["trajectory_reference"] = "hand grasp point"
    errs = [np.linalg.norm(traj[k] - truth[k]) for k in inside if k in traj]
    out["trajectory_rms_m"] = float(np.sqrt(np.mean(np.square(errs)))) if errs else None
    out["trajectory_coverage"] = len(errs) / max(1, len(inside))
    for name, key in (("hand", "hand_box"), ("object", "object_box")):
        ious = [box_iou(result[f"{name}_boxes"][k], gt[key][k]) for k in range(n) if gt[key][k] is not None]
        ious = np.array(ious, dtype=float)
        out[f"{name}_box_iou_median"] = float(np.nanmedian(ious)) if np.isfinite(ious).any() else None
        out[f"{name}_detection_rate"] = float(np.mean(np.isfinite(ious))) if len(ious) else None
        out[f"{name}_false_positives"] = int(sum(result[f"{name}_boxes"][k] is not None and gt[key][k] is None
                                                for k in range(n)))
    if result.get("tags") is not None and any(gt["tags"]):
        # Target set: tags of >= 20 px fully in view (>= 99 % of the printed tag, its white border included,
        # visible). Tags partly hidden (90-99 % visible: the other arm cuts their white border) are counted
        # apart: a detector may legitimately miss a tag without its quiet zone.
        found = total = found_partly = total_partly = 0
        rot, pos = [], []
        for k in range(n):
            det = {t["id"]: t for t in result["tags"][k]}
            for t in gt["tags"][k]:
                if t["visible_fraction"] < 0.9 or t["side_px"] < 20:
                    continue
                if t["visible_fraction"] < 0.99:
                    total_partly += 1
                    found_partly += t["id"] in det
                    continue
                total += 1
                if t["id"] in det:
                    found += 1
                    T = det[t["id"]].get("T_camera_tag")
                    if T is not None:
                        T, Tg = np.array(T), np.array(t["T_camera_tag"])
                        rot.append(rotation_angle(T[:3, :3], Tg[:3, :3]))
                        pos.append(float(np.linalg.norm(T[:3, 3] - Tg[:3, 3])))
        out["tag_detection_rate"] = found / total if total else None
        out["tag_detection_rate_partly_hidden"] = found_partly / total_partly if total_partly else None
        out["tag_rotation_error_median_rad"] = float(np.median(rot)) if rot else None
        out["tag_position_error_median_m"] = float(np.median(pos)) if pos else None
    out.update(handpose_errors(result.get("handpose"), gt))
    out["fps"] = result.get("timing", {}).get("fps")
    return out


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def true_closing_axis(gt: dict[str, Any], k: int, grasp: str) -> np.ndarray:
    """Frame ``k``'s true closing axis for a ``grasp`` of that type (see
    :mod:`studio.perception.handpose.gripper`), unit, world: for a power grasp the palm's long axis (the hand
    frame's x: towards the fingers), else the true pinch axis (thumb tip -> index tip) made square to the
    true palm normal (the hand frame's -z)."""
    T = np.asarray(gt["T_world_hand"][k], float)
    if grasp == "power":
        return T[:3, 0]
    a = np.asarray(gt["pinch_axis_world"][k], float)
    n = -T[:3, 2]
    y = a - (a @ n) * n
    return y / max(np.linalg.norm(y), 1e-12)


def _keypoint_errors(frames: list, gt: dict[str, Any]) -> tuple[list[float], list[float], list[float]]:
    """Pixel errors, and 3D errors (m) of measured and of inferred keypoints, over every frame."""
    px, meas, inf = [], [], []
    for k, f in enumerate(frames[:gt["frames"]]):
        if not f:
            continue
        if f.get("keypoints_px") is not None:
            px.extend(np.linalg.norm(np.asarray(f["keypoints_px"], float) - np.asarray(gt["hand_keypoints_px"][k]),
                                     axis=1).tolist())
        if f.get("world") is not None:
            true = np.asarray(gt["hand_keypoints_world"][k], float)
            for i, (p, src) in enumerate(zip(f["world"], f["source"], strict=True)):
                if p is not None:
                    (meas if src == 1 else inf).append(float(np.linalg.norm(np.asarray(p) - true[i])))
    return px, meas, inf


def handpose_errors(handpose: dict[str, Any] | None, gt: dict[str, Any]) -> dict[str, Any]:
    """Errors of the hand's keypoints and the gripper read from them (``Extraction.to_json()['handpose']``)
    against the synthetic ground truth ({} without either): keypoint error in pixels and in 3D (m; median,
    measured and inferred keypoints apart), the gripper's closing axis against the true one (deg, median;
    inside the true contact windows and in all frames; the true axis of the grasp type the gripper reads;
    for a pinch only frames whose true pinch axis is at least 30 deg from the palm normal, where a closing
    axis square to the approach is defined: their share is reported), the raw pinch axis against the true
    pinch axis, the approach axis against the true palm normal, and the keypoints' grasp point's RMS (m)
    inside the true contact windows."""
    if not handpose or not gt.get("hand_keypoints_world"):
        return {}
    frames = handpose.get("frames") or []
    inside = {k for s, e in gt["contact_windows"] for k in range(s, e + 1)}
    px, d3_meas, d3_inf = _keypoint_errors(frames, gt)
    close_in, close_all, pinch_in, appr_in, gp = [], [], [], [], []
    for k, f in enumerate(frames[:gt["frames"]]):
        g = f.get("gripper") if f else None
        if g is None:
            continue
        a, n = np.asarray(gt["pinch_axis_world"][k], float), -np.asarray(gt["T_world_hand"][k], float)[:3, 2]
        defined = g["grasp"] == "power" or np.linalg.norm(a - (a @ n) * n) >= np.sin(np.radians(30))
        err = _angle_deg(np.asarray(g["R"])[:, 1], true_closing_axis(gt, k, g["grasp"]))
        if defined:
            close_all.append(err)
        if k not in inside:
            continue
        if defined:
            close_in.append(err)
        pinch_in.append(_angle_deg(np.asarray(g["pinch_axis"]), a))
        appr_in.append(_angle_deg(np.asarray(g["R"])[:, 2], n))
        gp.append(float(np.linalg.norm(np.asarray(g["point"]) - np.asarray(gt["grasp_point_world"][k]))))

    def med(v):
        return float(np.median(v)) if v else None

    n3 = len(d3_meas) + len(d3_inf)
    return {"keypoint_px_error_median": med(px), "keypoint_error_median_m": med(d3_meas + d3_inf),
            "keypoint_error_measured_median_m": med(d3_meas), "keypoint_error_inferred_median_m": med(d3_inf),
            "keypoints_measured_fraction": len(d3_meas) / n3 if n3 else None,
            "closing_axis_error_median_deg": med(close_in),
            "closing_axis_defined_fraction": len(close_in) / len(pinch_in) if pinch_in else None,
            "closing_axis_error_all_median_deg": med(close_all),
            "pinch_axis_error_median_deg": med(pinch_in), "approach_axis_error_median_deg": med(appr_in),
            "grasp_point_rms_keypoints_m": float(np.sqrt(np.mean(np.square(gp)))) if gp else None,
            "grasp_point_coverage_keypoints": len(gp) / max(1, len(inside))}
