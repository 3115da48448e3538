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
    traj = {k: np.array(p) for k, p in zip(result["trajectory"]["frames"], result["trajectory"]["world"])}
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
    out["fps"] = result.get("timing", {}).get("fps")
    return out
