"""The tongs stage against the synthetic ground truth (:func:`evaluate`): TCP, width, d1-d3, tag detection
rates and pose errors, contact windows and phases."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from studio.perception.tags import (
    TagDetection,
)
from studio.perception.tongs.result import TongsResult
from studio.transforms import rotation_angle


def _gt_tag_ok(t: dict, width: int, height: int, inside_only: bool = False) -> bool:
    """A ground-truth tag that should be found: visible_fraction > 0.9 and side >= 20 px (and, with
    ``inside_only``, all corners at least 1 px inside the image)."""
    if not (t["visible_fraction"] > 0.9 and t["side_px"] >= 20):
        return False
    if inside_only:
        c = np.asarray(t["corners"], dtype=float)
        return bool(c.min() >= 1 and c[:, 0].max() < width - 1 and c[:, 1].max() < height - 1)
    return True


def _tag_errors(tags_per_frame: Sequence[Sequence[TagDetection]], gt: dict) -> dict[str, Any]:
    """Detection rate and pose errors of detected tags against ``gt["tags"]`` (synthetic ground truth)."""
    w, h = gt["width"], gt["height"]
    n_gt = n_hit = n_gt_in = n_hit_in = 0
    rot, pos = [], []
    for k, tags in enumerate(tags_per_frame):
        found = {d.id: d for d in tags}
        for t in gt["tags"][k]:
            d = found.get(t["id"])
            if _gt_tag_ok(t, w, h):
                n_gt += 1
                n_hit += d is not None
                if _gt_tag_ok(t, w, h, inside_only=True):
                    n_gt_in += 1
                    n_hit_in += d is not None
            if d is not None and d.T_camera_tag is not None:
                G = np.asarray(t["T_camera_tag"], dtype=float)
                rot.append(rotation_angle(d.T_camera_tag[:3, :3], G[:3, :3]))
                pos.append(float(np.linalg.norm(d.T_camera_tag[:3, 3] - G[:3, 3])))

    def q(a, p):
        return float(np.percentile(a, p)) if len(a) else float("nan")
    return {"gt_tags": n_gt, "detected_pct": 100.0 * n_hit / max(n_gt, 1),
            "gt_tags_inside": n_gt_in, "detected_pct_inside": 100.0 * n_hit_in / max(n_gt_in, 1),
            "rot_err_rad": q(rot, 50), "rot_err_rad_p95": q(rot, 95),
            "pos_err_mm": 1000 * q(pos, 50), "pos_err_mm_p95": 1000 * q(pos, 95), "poses": len(pos)}


def evaluate(bundle, tags_per_frame: Sequence[Sequence[TagDetection]], result: TongsResult) -> dict[str, Any]:
    """Errors of a tongs extraction against a synthetic bundle's ``ground_truth.json``.

    Returns a dict: ``tcp_rms_contact_mm`` (TCP position RMS error inside the ground truth's contact
    windows), ``tcp_rms_mm`` (all frames with a TCP), ``tcp_max_mm``, ``tcp_rot_median_rad``,
    ``width_err_median_mm`` / ``width_err_p95_mm`` / ``width_err_contact_max_mm``, ``d1_err_median_mm`` ..
    ``d3_err_median_mm``, ``window_start_err`` / ``window_end_err`` (frames, estimated minus true, per
    true window; None when unmatched), ``tcp_valid_pct``, and the tag figures of the detections
    (``detected_pct`` of ground-truth tags with visible_fraction > 0.9 and side >= 20 px,
    ``detected_pct_inside`` of those wholly inside the image, ``rot_err_rad``, ``pos_err_mm`` medians and p95).
    """
    gt = bundle.ground_truth()
    if gt is None or not gt.get("tongs"):
        raise ValueError("evaluate needs a synthetic tongs bundle (ground_truth.json with 'tongs')")
    n = len(bundle)
    g = gt["tongs"]
    tcp_gt = np.array([np.asarray(T, dtype=float)[:3, 3] for T in g["T_world_tcp"]])
    inwin = np.zeros(n, dtype=bool)
    for s, e in gt["contact_windows"]:
        inwin[s:e + 1] = True
    err = np.linalg.norm(result.tcp_positions() - tcp_gt, axis=1)
    rot = [rotation_angle(T[:3, :3], np.asarray(G, dtype=float)[:3, :3])
           for T, G in zip(result.T_world_tcp, g["T_world_tcp"]) if T is not None]
    werr = np.abs(result.opening_width - np.asarray(g["opening_width"], dtype=float))

    def nanq(a, p):
        a = np.asarray(a, dtype=float)
        a = a[np.isfinite(a)]
        return float(np.percentile(a, p)) if len(a) else float("nan")
    out: dict[str, Any] = {
        "tcp_rms_contact_mm": 1000 * float(np.sqrt(np.nanmean(err[inwin] ** 2))) if inwin.any() else float("nan"),
        "tcp_rms_mm": 1000 * float(np.sqrt(np.nanmean(err ** 2))) if np.isfinite(err).any() else float("nan"),
        "tcp_max_mm": 1000 * nanq(err, 100), "tcp_rot_median_rad": nanq(rot, 50),
        "tcp_valid_pct": 100.0 * float(result.valid.mean()) if n else 0.0,
        "width_err_median_mm": 1000 * nanq(werr, 50), "width_err_p95_mm": 1000 * nanq(werr, 95),
        "width_err_contact_max_mm": 1000 * nanq(werr[inwin], 100) if inwin.any() else float("nan"),
    }
    for key in ("d1", "d2", "d3"):
        gv = np.array([np.nan if v is None else v for v in g[key]], dtype=float)
        out[f"{key}_err_median_mm"] = 1000 * nanq(np.abs(getattr(result, key) - gv), 50)
    starts, ends = [], []
    for s, e in gt["contact_windows"]:
        best, ov = None, 0
        for s2, e2 in result.contact_windows:
            o = min(e, e2) - max(s, s2) + 1
            if o > ov:
                best, ov = (s2, e2), o
        starts.append(None if best is None else best[0] - s)
        ends.append(None if best is None else best[1] - e)
    out["window_start_err"], out["window_end_err"] = starts, ends
    out["windows_gt"], out["windows"] = gt["contact_windows"], result.contact_windows
    out.update(_tag_errors(tags_per_frame, gt))
    return out
