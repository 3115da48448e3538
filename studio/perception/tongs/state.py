"""The tongs' state from per-frame tags (:func:`tongs_state`): TCP pose, opening width, d1-d3, gap filling,
events (close/open), contact windows and task phases."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from studio.perception.tag_sizes import depth_size_warnings
from studio.perception.tongs.layout import _drop_inconsistent, _frame_from_axes, _Layout, _mean_rotation, _tag_pose
from studio.perception.tongs.result import TongsResult, _empty_result
from studio.perception.tongs.settings import TongsSettings
from studio.transforms import invert, make_T


def _frames_text(frames: Sequence[int], limit: int = 6) -> str:
    """'3-7, 12, 40-41' from sorted frame indices."""
    runs: list[list[int]] = []
    for k in frames:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    parts = [f"{a}" if a == b else f"{a}-{b}" for a, b in runs]
    return ", ".join(parts[:limit]) + (f" and {len(parts) - limit} more" if len(parts) > limit else "")


def _interp_gaps(valid: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """Gaps (start, end exclusive) of invalid frames between valid ones, at most ``max_gap`` long."""
    out = []
    n = len(valid)
    k = 0
    while k < n:
        if not valid[k]:
            j = k
            while j < n and not valid[j]:
                j += 1
            if k > 0 and j < n and j - k <= max_gap:
                out.append((k, j))
            k = j
        else:
            k += 1
    return out


def _median3(w: np.ndarray) -> np.ndarray:
    out = w.copy()
    for k in range(1, len(w) - 1):
        win = w[k - 1:k + 2]
        win = win[np.isfinite(win)]
        if len(win) == 3:
            out[k] = float(np.median(win))
    return out


def _nan_mean_filter(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` frames (odd; even rounds up) ignoring NaN; NaN stays NaN."""
    win = max(1, int(window) | 1)
    if win == 1:
        return x.copy()
    x2 = x.reshape(len(x), -1)
    ok = np.isfinite(x2)
    v = np.where(ok, x2, 0.0)
    r = win // 2
    pad_v = np.pad(v, ((r, r), (0, 0)))
    pad_c = np.pad(ok.astype(float), ((r, r), (0, 0)))
    cs_v = np.cumsum(pad_v, axis=0)
    cs_c = np.cumsum(pad_c, axis=0)
    cs_v = np.vstack([np.zeros((1, x2.shape[1])), cs_v])
    cs_c = np.vstack([np.zeros((1, x2.shape[1])), cs_c])
    s = cs_v[win:] - cs_v[:-win]
    c = cs_c[win:] - cs_c[:-win]
    out = np.where(ok & (c > 0), s / np.maximum(c, 1), np.nan)
    return out.reshape(x.shape)


def _derivative(x: np.ndarray, fps: float) -> np.ndarray:
    """Time derivative (per second) along axis 0: central differences, one-sided next to NaN or the ends."""
    x2 = x.reshape(len(x), -1)
    n = len(x2)
    out = np.full_like(x2, np.nan, dtype=float)
    if n < 2:
        return out.reshape(x.shape)
    ok = np.all(np.isfinite(x2), axis=1)
    for k in range(n):
        if not ok[k]:
            continue
        p = k > 0 and ok[k - 1]
        q = k < n - 1 and ok[k + 1]
        if p and q:
            out[k] = (x2[k + 1] - x2[k - 1]) * fps / 2
        elif q:
            out[k] = (x2[k + 1] - x2[k]) * fps
        elif p:
            out[k] = (x2[k] - x2[k - 1]) * fps
    return out.reshape(x.shape)


# Over 80 lines: per-frame measurement, gap filling and events read and write the same per-frame arrays
# (issue 15: split into measure / fill / events functions over TongsResult, next step).
def tongs_state(tags_per_frame: Sequence[Sequence[Any]], settings: TongsSettings | None,
                T_world_camera: np.ndarray, fps: float) -> TongsResult:
    """The tongs' TCP, width, d1..d3, events, contact windows and phases from the tags of every frame.

    Args:
        tags_per_frame: per frame, :class:`TagDetection` objects (or dicts with ``id`` and ``T_camera_tag``)
            with poses in the camera frame (m); tags without a pose are ignored.
        settings: :class:`TongsSettings` (defaults when None).
        T_world_camera: (4, 4) camera pose in the world (m), or (N, 4, 4) one per frame.
        fps: frames per second.
    Returns:
        :class:`TongsResult` (frames and definitions in the package docstring); never raises on missing
        tags: frames without tongs get None / NaN and the warnings say what happened.
    """
    st = settings or TongsSettings()
    n = len(tags_per_frame)
    Twc = np.asarray(T_world_camera, dtype=float)
    per_frame_cam = Twc.ndim == 3
    warnings: list[str] = []
    if n == 0:
        return _empty_result(0, fps, ["no frames"])
    lay = _Layout(st)
    left = [st.left_end, *st.left_fingers]
    right = [st.right_end, *st.right_fingers]
    pairs = list(zip(st.left_fingers, st.right_fingers, st.finger_tag_x))
    tongs_ids = set(left) | set(right)
    obj_ids = list(st.object_tags)
    off = np.asarray(st.tcp_offset, dtype=float)

    world: list[dict[int, np.ndarray]] = []
    n_posed = 0
    refused: list[int] = []
    inconsistent: list[int] = []
    for k, tags in enumerate(tags_per_frame):
        Tw = Twc[k] if per_frame_cam else Twc
        d: dict[int, np.ndarray] = {}
        for t in tags:
            i, T, status = _tag_pose(t)
            if T is None or (i not in tongs_ids and i not in obj_ids) or i in d:
                continue
            n_posed += 1
            if status.startswith("the depth puts the tag"):
                refused.append(k)   # the image pose and the depth disagree: a bad quad (partly hidden tag)
                continue
            d[i] = Tw @ T
        bad = _drop_inconsistent(d, lay, st.max_normal_spread_deg)
        if bad:
            inconsistent.append(k)
            for i in bad:
                del d[i]
        world.append(d)
    if refused:
        warnings.append(f"tags whose image pose the depth contradicts were left out in {len(set(refused))} frames "
                        f"({_frames_text(sorted(set(refused)))})")
    if inconsistent:
        warnings.append(f"tags at odds with the tongs' layout were left out in {len(inconsistent)} frames "
                        f"({_frames_text(inconsistent)})")
    if n_posed == 0:
        any_tags = any(len(t) for t in tags_per_frame)
        msg = ("tags were found but none has a pose (no tag size?)" if any_tags else
               "no tags were found in any frame: no tongs state (is this a tongs demonstration?)")
        return _empty_result(n, fps, [msg])

    T_ends: list[np.ndarray | None] = [None] * n      # end-tag midpoint frame in the world
    src = ["none"] * n
    width = np.full(n, np.nan)
    wsrc = ["none"] * n
    d123 = np.full((n, 3), np.nan)
    obj = np.full((n, 3), np.nan)
    layout_frames: list[int] = []
    width_layout_frames: list[int] = []
    flipped_frames: list[int] = []
    pending: list[int] = []
    facing = [(st.left_end, st.right_end), *[(p[0], p[1]) for p in pairs]][:3]

    def pair_gaps(P: dict[int, np.ndarray], y: np.ndarray | None) -> list[float]:
        """Finger gaps at the pads from each facing finger pair (:mod:`studio.perception.tongs`)."""
        out = []
        for l_id, r_id, x in pairs:
            if l_id in P and r_id in P:
                diff = P[l_id][:3, 3] - P[r_id][:3, 3]
                dy = float(diff @ y) if y is not None else float(np.linalg.norm(diff))
                a = lay.half_angle_from_distance(dy, x)
                gap = dy - 2 * st.finger_half_width * np.cos(a)
                out.append(gap * st.pad_x / x)
        return out

    for k, P in enumerate(world):
        for i in obj_ids:
            if i in P:
                obj[k] = P[i][:3, 3]
                break
        for j, (a_id, b_id) in enumerate(facing):
            if a_id in P and b_id in P:
                d123[k, j] = float(np.linalg.norm(P[a_id][:3, 3] - P[b_id][:3, 3]))
        if not any(i in P for i in tongs_ids):
            continue
        R = None
        if st.left_end in P and st.right_end in P:
            p0, p3 = P[st.left_end][:3, 3], P[st.right_end][:3, 3]
            n0, n3 = P[st.left_end][:3, 2], P[st.right_end][:3, 2]
            z = n0 + n3
            if float(n0 @ n3) < np.cos(np.radians(st.max_normal_spread_deg)):
                # the end tags disagree (an image-only pose flipped): the normals that agree with most tags
                ns = [P[i][:3, 2] for i in P if i in tongs_ids]
                votes = [sum(float(a @ b) > np.cos(np.radians(st.max_normal_spread_deg)) for b in ns) for a in ns]
                good = [a for a, v in zip(ns, votes) if v == max(votes)]
                z = np.sum(good, axis=0)
                flipped_frames.append(k)
            mids = [0.5 * (P[l][:3, 3] + P[r][:3, 3]) for l, r, _ in pairs if l in P and r in P]
            origin = 0.5 * (p0 + p3)
            x = (np.mean(mids, axis=0) - origin) if mids else (P[st.left_end][:3, 0] + P[st.right_end][:3, 0])
            R = _frame_from_axes(z, x)
            if R is not None:
                T_ends[k] = make_T(R, origin)
                src[k] = "ends"
        gaps = pair_gaps(P, None if R is None else R[:, 1])
        if gaps:
            width[k] = float(np.mean(gaps))
            wsrc[k] = "fingers"
        else:
            a = lay.fit_half_angle(P)
            if a is not None:
                width[k] = lay.width(a)
                wsrc[k] = "layout"
                width_layout_frames.append(k)
        if T_ends[k] is None:
            pending.append(k)

    # layout fallback: the half-angle from this frame's width, else the nearest frames' width
    if pending:
        known = np.nonzero(np.isfinite(width))[0]
        for k in pending:
            P = world[k]
            if np.isfinite(width[k]):
                w = width[k]
            elif len(known):
                w = float(np.interp(k, known, width[known]))
            else:
                w = lay.width(0.1)
            a = lay.half_angle_from_width(w)
            Ts = [P[i] @ invert(lay.T_ends_tag(i, a)) for i in P if i in tongs_ids]
            R = _mean_rotation([T[:3, :3] for T in Ts])
            T_ends[k] = make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))
            src[k] = "layout"
            layout_frames.append(k)
    if layout_frames:
        warnings.append(f"an end tag is hidden in {len(layout_frames)} frames ({_frames_text(layout_frames)}): the "
                        "TCP there comes from the visible tags and the tongs' known layout")
    if flipped_frames:
        warnings.append(f"the end tags' normals disagree by more than {st.max_normal_spread_deg:.0f} deg in "
                        f"{len(flipped_frames)} frames ({_frames_text(flipped_frames)}): the tongs' z there is the "
                        "normal most tags agree on")
    if width_layout_frames:
        warnings.append(f"no facing finger tags in {len(width_layout_frames)} frames "
                        f"({_frames_text(width_layout_frames)}): the width there comes from the other tags and "
                        "the tongs' layout")

    T_tcp: list[np.ndarray | None] = [None if T is None else T @ make_T(np.eye(3), off) for T in T_ends]

    # interpolate short gaps
    valid = np.array([T is not None for T in T_tcp])
    interp_frames: list[int] = []
    for s, e in _interp_gaps(valid, st.max_gap_frames):
        A, B = T_tcp[s - 1], T_tcp[e]
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))
        # positions: a cubic through up to 4 measured frames either side (the motion curves), else a line
        ks = [j for j in range(max(0, s - 4), min(n, e + 4)) if valid[j]]
        spline = None
        if sum(j < s for j in ks) >= 2 and sum(j >= e for j in ks) >= 2:
            spline = CubicSpline(ks, np.array([T_tcp[j][:3, 3] for j in ks]), bc_type="natural")
        for k in range(s, e):
            f = (k - s + 1) / (e - s + 1)
            pos = spline(k) if spline is not None else (1 - f) * A[:3, 3] + f * B[:3, 3]
            T_tcp[k] = make_T(slerp([f]).as_matrix()[0], pos)
            src[k] = "interpolated"
            interp_frames.append(k)
    wvalid = np.isfinite(width)
    for s, e in _interp_gaps(wvalid, st.max_gap_frames):
        for k in range(s, e):
            f = (k - s + 1) / (e - s + 1)
            width[k] = (1 - f) * width[s - 1] + f * width[e]
            wsrc[k] = "interpolated"
    missing = [k for k in range(n) if T_tcp[k] is None]
    if interp_frames:
        warnings.append(f"no tongs tag in {len(interp_frames)} frames ({_frames_text(interp_frames)}): interpolated")
    if missing:
        warnings.append(f"no tongs tag in {len(missing)} frames ({_frames_text(missing)}): no TCP there")
    warnings += depth_size_warnings(tags_per_frame)     # a tag size the depth contradicts: the user's fix

    res = TongsResult(fps, T_tcp, src, width, wsrc, d123[:, 0].copy(), d123[:, 1].copy(), d123[:, 2].copy(), obj,
                      warnings=warnings, smoothing_window=st.smoothing_window)
    _events_and_windows(res, st)
    res.phases = _phases(res, st)
    return res


def _events_and_windows(res: TongsResult, st: TongsSettings) -> None:
    """Open/close events with hysteresis around each grasp plateau; contact windows (:mod:`studio.perception.tongs`)."""
    w = _median3(res.opening_width)
    ok = np.isfinite(w)
    n = len(w)
    if ok.sum() < 3:
        res.warnings.append("the opening width is unknown in almost every frame: no open/close events")
        return
    lo, hi = float(np.nanpercentile(w, 3)), float(np.nanpercentile(w, 97))
    if hi - lo < st.min_stroke_m:
        res.warnings.append(f"the tongs' width stays within {1000 * (hi - lo):.1f} mm "
                            f"({1000 * lo:.1f}-{1000 * hi:.1f} mm): no open/close events")
        return
    mid = 0.5 * (lo + hi)
    low = ok & (w < mid)
    # closed stretches (below mid-stroke), bridging runs of unknown width up to event_gap_frames long
    segs: list[list[int]] = []
    for k in np.nonzero(low)[0]:
        if segs and k - segs[-1][1] - 1 <= st.event_gap_frames and not np.any(ok[segs[-1][1] + 1:k]):
            segs[-1][1] = int(k)
        elif segs and k == segs[-1][1] + 1:
            segs[-1][1] = int(k)
        else:
            segs.append([int(k), int(k)])
    last_end = -1
    for s, e in segs:
        if s <= last_end:
            continue
        vals = w[s:e + 1][np.isfinite(w[s:e + 1])]
        if len(vals) < st.min_closed_frames:
            continue
        plateau = float(np.median(vals))
        thr_close = plateau + st.close_margin_m
        thr_open = thr_close + st.hysteresis_m
        # close: walk back from the stretch's start while within the close threshold
        c = s
        while c - 1 > last_end and (not ok[c - 1] or w[c - 1] <= thr_close):
            c -= 1
        while c <= e and not (ok[c] and w[c] <= thr_close):
            c += 1
        if c > e:
            continue
        o = c
        while o < n and (not ok[o] or w[o] <= thr_open):
            o += 1
        last_end = o
        if o >= n:
            res.warnings.append(f"the tongs close at frame {c} and do not open again before the end")
        # the object between the fingers?
        inside, seen = 0, 0
        for f in range(c, min(o, n)):
            T = res.T_world_tcp[f]
            if T is None or not np.all(np.isfinite(res.object_world[f])):
                continue
            q = T[:3, :3].T @ (res.object_world[f] - T[:3, 3])
            seen += 1
            half = 0.5 * (w[f] if np.isfinite(w[f]) else plateau)
            if abs(q[1]) <= half + st.object_margin_m and abs(q[0]) <= 0.04 + st.object_margin_m \
                    and abs(q[2]) <= 0.05 + st.object_margin_m:
                inside += 1
        res.events.append({"frame": int(c), "type": "close"})
        if o < n:
            res.events.append({"frame": int(o), "type": "open"})
        if seen and inside < 0.5 * seen:
            res.warnings.append(f"the tongs close at frame {c} (width {1000 * plateau:.1f} mm) but the object's tag "
                                "is not between the fingers: no contact window")
            continue
        res.contact_windows.append([int(c), int(min(o, n) - 1)])
        res.grasp_widths.append(plateau)
    if not res.events:
        res.warnings.append("the tongs never close on anything: no events")


def _phases(res: TongsResult, st: TongsSettings) -> list[str]:
    n = res.n_frames
    p = res.tcp_positions()
    ok = np.all(np.isfinite(p), axis=1)
    phases = ["initial"] * n
    if not ok.any():
        return phases
    ps = _nan_mean_filter(p, 5)
    speed = np.linalg.norm(_derivative(ps, res.fps), axis=1)
    first = np.nonzero(ok)[0]
    rest = np.nanmedian(p[first[:5]], axis=0)
    closes = [e["frame"] for e in res.events if e["type"] == "close"]
    opens = [e["frame"] for e in res.events if e["type"] == "open"]
    t_close = closes[0] if closes else n
    # motion start: the last slow frame before the TCP is start_distance_m from its resting place
    far = np.nonzero(ok & (np.linalg.norm(p - rest, axis=1) > st.start_distance_m))[0]
    far = far[far <= t_close] if len(far) else far
    start = int(far[0]) if len(far) else t_close
    while start > 0 and not (np.isfinite(speed[start - 1]) and speed[start - 1] < st.start_speed_m_s):
        start -= 1
    start = min(start, t_close)
    for k in range(start, n):
        phases[k] = "picking"
    if not closes:
        return phases
    t_open = opens[-1] if opens and opens[-1] > t_close else n
    for k in range(t_close, t_open):
        phases[k] = "manipulation"
    if t_open >= n:
        return phases
    p_rel = p[t_open] if ok[t_open] else (p[t_open - 1] if t_open > 0 and ok[t_open - 1] else None)
    leave = n
    if p_rel is not None:
        far = np.nonzero(ok & (np.linalg.norm(p - p_rel, axis=1) > st.leave_distance_m))[0]
        far = far[far > t_open]
        leave = int(far[0]) if len(far) else n
    for k in range(t_open, n):
        phases[k] = "placing" if k < leave else "target"
    return phases
