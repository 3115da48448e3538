"""The contact cues over time (the 3D contact model, :mod:`studio.perception.contact.decide`), drawn as an
image like :mod:`app.ui.plots`: why a window is where it is.

Top: the hand-object gap in 3D (mm, clipped at ``GAP_MAX_MM``; NaN = unknown leaves a gap) with the
``touch_m`` and ``release_m`` lines; below it the hand's aperture (its metric size, mm). Then one strip of
the touch state (touching in 3D / the hand covers the object) and one strip of the judged contacts, each
labelled with its kind, deciding cue and confidence (grasp windows filled, pushes and pass-overs outlined).
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from app.ui import CONTACT_COLOR
from app.ui.plots import GRID, INK, LEFT, MUTED, RIGHT, WIDTH, Plot, _bars, _Canvas, _frame_axis, _runs, _time_ticks

GAP_MAX_MM = 100.0
GAP_COLOR = (35, 75, 140)
APERTURE_COLOR = (230, 90, 20)
TOUCH_COLOR = (40, 160, 70)
COVERED_COLOR = (170, 210, 170)
OTHER_COLOR = (120, 120, 120)


def _series(vals: Sequence[float | None] | None, scale: float) -> np.ndarray | None:
    if vals is None:
        return None
    return np.array([np.nan if v is None else scale * float(v) for v in vals], dtype=float)


def _line(c: _Canvas, y: np.ndarray, x0: float, dx: float, y_of, color) -> None:
    for k in range(len(y) - 1):
        if np.isfinite(y[k]) and np.isfinite(y[k + 1]):
            cv2.line(c.img, (int(x0 + k * dx), y_of(y[k])), (int(x0 + (k + 1) * dx), y_of(y[k + 1])), color, 2,
                     cv2.LINE_AA)


def cue_plot(n_frames: int, fps: float, signals: dict, touch_m: float, release_m: float,
             width: int = WIDTH) -> Plot | None:
    """The cue image of an extraction's ``signals`` (None when they hold no 3D cues: the box model)."""
    gap = _series(signals.get("gap_m"), 1000.0)
    if gap is None:
        return None
    n = max(1, int(n_frames))
    ap = _series(signals.get("aperture_m"), 1000.0)
    top, plot_h, ap_h, strip_h, sgap = 22, 110, 50, 20, 6
    height = top + plot_h + sgap + ap_h + 2 * (strip_h + sgap) + 40
    c = _Canvas(width, height)
    x0, dx = _frame_axis(n, width)
    x1 = width - RIGHT
    y0, y1 = top, top + plot_h

    def y_gap(v):
        return int(round(y1 - min(max(v, 0.0), GAP_MAX_MM) / GAP_MAX_MM * plot_h))

    for v in (0, 25, 50, 75, 100):
        cv2.line(c.img, (int(x0), y_gap(v)), (x1, y_gap(v)), GRID, 1)
        c.text((LEFT - 8, y_gap(v)), f"{v:g}", 16, MUTED, "rm")
    c.text((6, y0 + 4), "gap mm", 20, INK)
    for thr, label, col in ((touch_m, "touch", TOUCH_COLOR), (release_m, "release", MUTED)):
        yt = y_gap(1000.0 * thr)
        for xs in range(int(x0), x1, 16):
            cv2.line(c.img, (xs, yt), (min(x1, xs + 9), yt), col, 2)
        c.text((int(x0) + (4 if label == "touch" else 110), yt - 3), f"{label} {1000 * thr:.0f} mm", 16, col, "lb")
    gap_plot = np.where(np.isinf(gap), GAP_MAX_MM, gap)        # apart in the image: off the top
    _line(c, gap_plot, x0, dx, y_gap, GAP_COLOR)
    y = y1 + sgap
    if ap is not None and np.isfinite(ap).any():
        lo, hi = float(np.nanmin(ap)), float(np.nanmax(ap))
        hi = hi if hi - lo > 1e-6 else lo + 1.0

        def y_ap(v):
            return int(round(y + ap_h - (v - lo) / (hi - lo) * ap_h))
        cv2.line(c.img, (int(x0), y + ap_h), (x1, y + ap_h), GRID, 1)
        _line(c, ap, x0, dx, y_ap, APERTURE_COLOR)
        c.text((6, y + ap_h // 2), "aperture", 18, APERTURE_COLOR, "lm")
        c.text((LEFT - 8, y + 2), f"{hi:.0f}", 15, MUTED, "ra")
        c.text((LEFT - 8, y + ap_h), f"{lo:.0f} mm", 15, MUTED, "rb")
    y += ap_h + sgap
    state = np.asarray(signals.get("touch_state") or [], float)
    cv2.rectangle(c.img, (int(x0), y), (x1, y + strip_h), (246, 246, 246), -1)
    _bars(c, _runs(state == 0.5), x0, dx, y, strip_h, COVERED_COLOR, True)
    _bars(c, _runs(state == 1.0), x0, dx, y, strip_h, TOUCH_COLOR, True)
    c.text((6, y + strip_h // 2), "touch 3D", 18, INK, "lm")
    y += strip_h + sgap
    cv2.rectangle(c.img, (int(x0), y), (x1, y + strip_h), (246, 246, 246), -1)
    for ct in signals.get("contacts") or []:
        s, e = ct["window"]
        grasp = ct["kind"] == "grasp"
        _bars(c, [[s, e]], x0, dx, y, strip_h, CONTACT_COLOR if grasp else OTHER_COLOR, grasp)
        label = f"{ct['kind']} · {ct['cue']} · {ct['confidence']:.2f}"
        c.text((int(x0 + 0.5 * (s + e) * dx), y + strip_h // 2), label, 15, (255, 255, 255) if grasp else INK, "mm")
    c.text((6, y + strip_h // 2), "contacts", 18, INK, "lm")
    y += strip_h + sgap
    _time_ticks(c, n, fps, x0, dx, y + 2)
    return Plot(c.finish(), x0, dx, y0, y, n)


def cue_summary(signals: dict) -> str:
    """One markdown line per judged contact: frames, kind, deciding cue, confidence and the cue values."""
    lines = []
    for ct in signals.get("contacts") or []:
        s, e = ct["window"]
        cues = ct.get("cues") or {}
        parts = []
        if cues.get("min_gap_m") is not None:
            parts.append(f"gap {1000 * cues['min_gap_m']:.0f} mm")
        if cues.get("comotion") is not None:
            parts.append(f"co-motion {cues['comotion']:.2f}")
        if cues.get("rise_m") is not None:
            parts.append(f"rise {100 * cues['rise_m']:.1f} cm")
        if cues.get("closing") is not None:
            parts.append(f"closing {100 * cues['closing']:.0f} %")
        lines.append(f"- [{s}, {e}] **{ct['kind']}** by *{ct['cue']}*, confidence {ct['confidence']:.2f}"
                     + (f" ({', '.join(parts)})" if parts else ""))
    return "\n".join(lines)
