"""``OUT/report.html``: the batch as one static page that opens from disk (no server, no scripts fetched).

The summary table (every demo with its flags, contact windows, plan validity and simulated success), then
per task the DeepClaw 2.0 Fig. 6 view (:mod:`studio.dataset.stats`): position, velocity and acceleration
of the grasp point (tongs: the TCP) against time, coloured by phase, raw and after the mean filter, as
inline SVG. Hand-written SVG polylines: no plotting library is installed in the studio's environment, and
polylines are all these plots need.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

PHASE_COLOURS = {"initial": "#8c8c8c", "picking": "#1f77b4", "manipulation": "#2ca02c", "placing": "#ff7f0e",
                 "target": "#9467bd"}
_CSS = """body{font:14px system-ui,sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}th{background:#f3f3f3}
.bad{color:#b00}.warn{color:#a60}.good{color:#070}svg{background:#fff;border:1px solid #ddd;margin:4px}
.legend span{display:inline-block;margin-right:1em}.legend i{display:inline-block;width:1em;height:.6em;margin-right:.3em}
small{color:#666}"""


def _table(summary: dict) -> str:
    head = "".join(f"<th>{h}</th>" for h in ("id", "task", "frames", "contact windows", "plan valid", "success",
                                                  "flags", "warnings / error"))
    rows = []
    for d in summary["demos"]:
        succ = {True: "<span class=good>yes</span>", False: "<span class=bad>no</span>", None: "–"}[d["success"]]
        valid = {True: "yes", False: "<span class=warn>no</span>", None: "–"}[d["plan_valid"]]
        notes = (f"<span class=bad>{html.escape(d['error'])}</span>" if d["error"]
                 else "<br>".join(html.escape(w) for w in d["warnings"]))
        wins = " ".join(f"{s}–{e}" for s, e in d["contact_windows"] or []) or "none"
        rows.append(f"<tr><td>{html.escape(d['id'])}</td><td>{d['task'] or '?'}</td><td>{d['frames'] or '–'}</td>"
                    f"<td>{wins}</td><td>{valid}</td><td>{succ}</td><td>{', '.join(d['flags'])}</td><td>{notes}</td></tr>")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"


def svg_plot(series: list[tuple[np.ndarray, np.ndarray, str, float]], title: str, unit: str,
             width: int = 420, height: int = 150) -> str:
    """A line plot: ``series`` of (t s, values, colour, opacity); NaN breaks a line. Axes with min/max labels."""
    ts = [t for t, v, _c, _o in series if len(t)]
    vs = [v[np.isfinite(v)] for _t, v, _c, _o in series]
    vs = [v for v in vs if v.size]
    if not ts or not vs:
        return ""
    t0, t1 = min(float(t.min()) for t in ts), max(float(t.max()) for t in ts)
    v0, v1 = min(float(v.min()) for v in vs), max(float(v.max()) for v in vs)
    t1, v1 = (t1 if t1 > t0 else t0 + 1.0), (v1 if v1 > v0 else v0 + 1e-9)
    L, R, T, B = 52, 8, 18, 18

    def xy(t, v):
        return L + (t - t0) / (t1 - t0) * (width - L - R), T + (v1 - v) / (v1 - v0) * (height - T - B)

    lines = []
    for t, v, colour, alpha in series:
        parts, cur = [], []
        for a, b in zip(t, v, strict=True):
            if np.isfinite(b):
                x, y = xy(a, b)
                cur.append(f"{x:.1f},{y:.1f}")
            elif cur:
                parts.append(cur)
                cur = []
        if cur:
            parts.append(cur)
        lines += [f'<polyline fill="none" stroke="{colour}" stroke-opacity="{alpha}" stroke-width="1.3" '
                  f'points="{" ".join(p)}"/>' for p in parts if len(p) > 1]
    axes = (f'<text x="4" y="{T + 4}" font-size="10">{v1:.3g}</text><text x="4" y="{height - B}" font-size="10">'
            f'{v0:.3g}</text><text x="{L}" y="{height - 4}" font-size="10">{t0:.2g} s</text>'
            f'<text x="{width - R - 30}" y="{height - 4}" font-size="10">{t1:.2g} s</text>'
            f'<text x="{L}" y="12" font-size="11">{html.escape(title)} ({unit})</text>'
            f'<rect x="{L}" y="{T}" width="{width - L - R}" height="{height - T - B}" fill="none" stroke="#bbb"/>')
    return f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">{axes}{"".join(lines)}</svg>'


def _legend() -> str:
    return "<p class=legend>" + "".join(f'<span><i style="background:{c}"></i>{p}</span>'
                                        for p, c in PHASE_COLOURS.items()) + "</p>"


def _task_section(task: str, stats: dict) -> str:
    from studio.dataset.stats import QUANTITIES

    parts = [f"<h2>{html.escape(task)}: {len(stats['demos'])} demo(s)</h2>", _legend()]
    table = ["<table><tr><th>phase</th><th>demos</th><th>mean duration s</th><th>mean speed m/s</th>"
             "<th>peak speed m/s (filtered)</th><th>peak accel. m/s² (raw / filtered)</th></tr>"]
    for ph, a in stats["phases"].items():
        table.append(f"<tr><td>{ph}</td><td>{a['demos']}</td><td>{a['duration_s']:.2f}</td><td>{a['mean_speed']:.3f}</td>"
                     f"<td>{a['peak_speed_filtered']:.3f}</td><td>{a['peak_accel']:.2f} / {a['peak_accel_filtered']:.2f}"
                     "</td></tr>")
    parts.append("".join(table) + "</table>")
    for qty, unit in QUANTITIES:
        for filtered in (False, True):
            series = []
            for d in stats["demos"]:
                t = np.asarray(d["t"], float)
                v = np.asarray(d[f"{qty}_filtered" if filtered else qty], float)
                for ph, (s, e) in d["phases"].items():
                    if e >= s:
                        series.append((t[s:e + 2], v[s:e + 2], PHASE_COLOURS[ph], 0.75))   # joins the next phase
            parts.append(svg_plot(series, f"{qty}{' after the mean filter' if filtered else ', raw'}", unit))
    return "<section>" + "".join(parts) + "</section>"


def write_report(out: str | Path) -> Path:
    """Write ``OUT/report.html`` from ``OUT/summary.json`` and the demos' ``extraction.json``; its path."""
    from studio.dataset.stats import dataset_stats

    out = Path(out)
    summary = json.loads((out / "summary.json").read_text())
    body = [f"<h1>Batch report</h1><p>{summary['counts']['demos']} demo(s): {summary['counts']['ok']} processed, "
            f"{summary['counts']['errors']} error(s), {summary['counts']['success']} simulated successfully.</p>"]
    body += [f"<p class=warn>{html.escape(w)}</p>" for w in summary["warnings"]]
    body.append(_table(summary))
    stats = dataset_stats(out, summary)
    (out / "stats.json").write_text(json.dumps(stats))
    for task, st in stats.items():
        body.append(_task_section(task, st))
    body.append("<p><small>Phases: initial state (before the grasp point moves), picking (moving until the first "
                "contact), manipulation (in contact), placing (the end of the contact, once the grasp point stays "
                "near where it lets go), target state (after the last contact). Velocity and acceleration are "
                "finite differences at the frame rate; the mean filter is a centred moving average.</small></p>")
    page = (f"<!doctype html><html><head><meta charset=utf-8><title>batch report</title><style>{_CSS}</style>"
            f"</head><body>{''.join(body)}</body></html>")
    path = out / "report.html"
    path.write_text(page)
    return path
