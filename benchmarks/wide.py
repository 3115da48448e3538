"""``studio bench perception --wide``: perception on the wide synthetic distribution, figures per condition.

Renders (once; cached on disk) ``--demos`` TEST demonstrations of :mod:`studio.synth.conditions` (seeds
2000.. of :data:`~studio.synth.conditions.TEST_SEEDS`: two thirds ``pick_place``, one third ``box_open``;
the tuning seeds 1000-1199 only with ``--tuning``, for tuning rules), 90 frames at 480x360 and 30 fps each (3 s; the size keeps 60
demonstrations renderable in about an hour on two shared cores). Each is extracted
with today's default settings and with the thesis' box-overlap contact model (``contact.model = boxes``),
and compared with the ground truth. The expected contact windows are the ground truth's for a grasp and
none for a push or a pass (the issue: no window for a hand that only passes over or pushes).

Printed per named condition (a demonstration counts in every condition it falls into), worst first:
demonstrations with no missed and no extra window, with every window start/end within 3 frames, missed and
extra windows, start/end error median and worst (|frames|), grasp-point RMS inside the true windows (mm),
hand / object box IoU (median of the demonstrations' medians). Then every failure, named by its seed,
conditions and the cue the extraction gives (``signals.window_cues`` / ``signals.contacts``).

Cache: ``$STUDIO_CACHE_DIR/synth`` (default ``~/.cache/studio/synth``), one bundle per task, seed, frame
count, size and :data:`WIDE_VERSION`; rendering runs in a pool of 2 processes.
"""

from __future__ import annotations

import importlib
import os
import sys
from contextlib import contextmanager
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

WIDE_VERSION = 1          # bump when the wide generator changes what it renders (invalidates the cache)
FRAMES, WIDTH, HEIGHT = 90, 480, 360   # 3 s at 30 fps; 480x360 keeps 60 demos renderable in ~1 h on 2 busy cores


def cache_dir() -> Path:
    return Path(os.environ.get("STUDIO_CACHE_DIR", "~/.cache/studio")).expanduser() / "synth"


def demo_list(demos: int, tuning: bool = False) -> list[tuple[str, int]]:
    """(task, seed) of the first ``demos`` test demonstrations (``tuning``: tuning demonstrations, seeds
    1000..): 2/3 pick_place, 1/3 box_open."""
    from studio.errors import SettingsError
    from studio.synth.conditions import TEST_SEEDS, TUNING_SEEDS

    seeds = TUNING_SEEDS if tuning else TEST_SEEDS
    n_box = demos // 3
    n_pick = demos - n_box
    if demos < 1 or n_pick > len(seeds):
        raise SettingsError(f"--demos must be between 1 and {len(seeds)}, got {demos}")
    first = seeds.start
    return [("pick_place", first + i) for i in range(n_pick)] + [("box_open", first + i) for i in range(n_box)]


def bundle_path(task: str, seed: int, frames: int = FRAMES, width: int = WIDTH, height: int = HEIGHT) -> Path:
    return cache_dir() / f"{task}_{seed}_{frames}f_{width}x{height}_wide{WIDE_VERSION}"


def _render(job: tuple[str, int, int, int, int]) -> str:
    """Render one wide demonstration into the cache (runs in a pool process)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from studio.synth import generate

    task, seed, frames, width, height = job
    return str(generate(task, bundle_path(task, seed, frames, width, height), seed=seed, frames=frames,
                        width=width, height=height, wide=True))


def _valid(p: Path) -> bool:
    return (p / "ground_truth.json").is_file() and (p / "meta.json").is_file()


def ensure_rendered(jobs: list[tuple[str, int]], frames: int = FRAMES, width: int = WIDTH, height: int = HEIGHT,
                    processes: int = 2, on_done=None) -> dict[tuple[str, int], Path]:
    """The cached bundle of every (task, seed), rendering the missing ones with ``processes`` processes."""
    out = {(t, s): bundle_path(t, s, frames, width, height) for t, s in jobs}
    missing = [(t, s, frames, width, height) for (t, s), p in out.items() if not _valid(p)]
    if on_done is not None:
        on_done(len(out) - len(missing))
    if missing:
        cache_dir().mkdir(parents=True, exist_ok=True)
        with ProcessPoolExecutor(max_workers=max(1, min(processes, len(missing))),
                                 mp_context=get_context("spawn")) as ex:
            for _ in ex.map(_render, missing):
                if on_done is not None:
                    on_done(1)
    return out


# --------------------------------------------------------------------------------------------------
# evaluation of one demonstration and the figures per condition
# --------------------------------------------------------------------------------------------------

WORST_OK = 3          # frames: a window whose start and end are within this many frames is on time


def expected_windows(gt: dict) -> list[list[int]]:
    """The windows a contact model should report: the true contact windows of a grasp, none otherwise."""
    return [list(w) for w in gt["contact_windows"]] if gt.get("interaction", "grasp") == "grasp" else []


def _cue_of(result: dict, window: list[int]) -> str:
    """What the extraction says decided ``window`` (its cue, kind and confidence when it gives them)."""
    for c in (result.get("signals") or {}).get("window_cues") or []:
        if list(c.get("window", [])) == list(window):
            conf = c.get("confidence")
            return f"cue {c.get('cue')}" + ("" if conf is None else f", confidence {conf:.2f}")
    if (result.get("signals") or {}).get("model") == "boxes":
        return "cue box overlap"            # the box model's only cue; it gives no confidence
    return "cue not given"


def _said_near(result: dict, window: list[int]) -> str:
    """The contacts the extraction judged around a true window it did not report (kind and cue), if any."""
    said = []
    for c in (result.get("signals") or {}).get("contacts") or []:
        s, e = c.get("window", [0, -1])
        if min(e, window[1]) >= max(s, window[0]):
            said.append(f"judged a {c.get('kind')} [{s}, {e}] (cue {c.get('cue')})")
    return "; ".join(said) or "no contact candidate"


def judge(result: dict, gt: dict) -> dict:
    """Metrics of one extraction (``Extraction.to_json()``) against the wide ground truth ``gt``."""
    import numpy as np

    from studio.evaluate import evaluate, match_windows
    from studio.synth.conditions import Conditions

    truth = expected_windows(gt)
    ev = evaluate(result, {**gt, "contact_windows": truth})
    found = [list(w) for w in result["contact_windows"]]
    pairs = match_windows(found, truth)
    matched = {tuple(f) for _, f in pairs if f is not None}
    failures = [f"missed window {t} ({_said_near(result, t)})" for t, f in pairs if f is None]
    failures += [f"extra window {f} ({_cue_of(result, f)})" for f in found if tuple(f) not in matched]
    for t, f in pairs:
        if f is not None and max(abs(f[0] - t[0]), abs(f[1] - t[1])) > WORST_OK:
            failures.append(f"window {f} vs true {t}: start {f[0] - t[0]:+d}, end {f[1] - t[1]:+d} frames "
                            f"({_cue_of(result, f)})")
    if gt.get("interaction") == "push" and gt["contact_windows"]:
        kinds = [c.get("kind") for c in (result.get("signals") or {}).get("contacts") or []]
        ev["push_named"] = "push" in kinds
    errs = [abs(e) for e in ev["window_start_errors"] + ev["window_end_errors"]]
    ev.update(conditions=Conditions.from_json(gt["conditions"]).names(), interaction=gt.get("interaction"), failures=failures,
              extra=sum(tuple(f) not in matched for f in found),
              windows_ok=not any(f is None for _, f in pairs) and all(tuple(f) in matched for f in found),
              timing_ok=all(e <= WORST_OK for e in errs), worst=max(errs) if errs else None,
              median=float(np.median(errs)) if errs else None)
    return ev


def per_condition(rows: list[dict]) -> list[dict]:
    """Figures per named condition (and ``all``), the worst condition first."""
    import numpy as np

    names = ["all"] + sorted({n for r in rows for n in r["conditions"]})
    out = []
    for name in names:
        rs = [r for r in rows if name == "all" or name in r["conditions"]]
        starts = [abs(e) for r in rs for e in r["window_start_errors"]]
        ends = [abs(e) for r in rs for e in r["window_end_errors"]]
        traj = [r["trajectory_rms_m"] for r in rs if r["trajectory_rms_m"] is not None]

        def med(key, rs=rs):
            v = [r[key] for r in rs if r.get(key) is not None]
            return float(np.median(v)) if v else None

        out.append({"condition": name, "demos": len(rs),
                    "windows_ok": float(np.mean([r["windows_ok"] for r in rs])),
                    "timing_ok": float(np.mean([r["timing_ok"] for r in rs])),
                    "missed": sum(r["windows_missed"] for r in rs), "extra": sum(r["extra"] for r in rs),
                    "start_median": float(np.median(starts)) if starts else None,
                    "start_worst": max(starts) if starts else None,
                    "end_median": float(np.median(ends)) if ends else None, "end_worst": max(ends) if ends else None,
                    "traj_rms_mm": 1000 * float(np.sqrt(np.mean(np.square(traj)))) if traj else None,
                    "traj_median_mm": 1000 * float(np.median(traj)) if traj else None,
                    "hand_iou": med("hand_box_iou_median"), "object_iou": med("object_box_iou_median")})
    head, rest = out[0], out[1:]
    rest.sort(key=lambda c: (c["windows_ok"], c["timing_ok"], -(c["traj_rms_mm"] or 0.0)))
    return [head] + rest


@contextmanager
def _progress(label: str, total: int):
    """``advance(n=1)`` of a rich progress bar on a terminal (silent otherwise), as the CLI's bars."""
    if not sys.stderr.isatty():
        yield lambda *a, **k: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  transient=True) as prog:
        task = prog.add_task(label, total=total)
        yield lambda *a, n=1, **k: prog.advance(task, n)


METHODS = {"studio (default)": {}, "boxes (the overlap rule, before the 3D model)": {"contact": {"model": "boxes"}}}
ORACLE_NOTE = ("ORACLE HAND (a diagnostic, not the product's figure): the hand box and grasp point of every frame are "
               "the render's ground truth, so the figures judge the object and contact stages alone")


def oracle_hand_annotations(gt: dict) -> dict:
    """The user-edit annotations that replace the detected hand by the true one: the true hand box (pixels,
    its visible pixels, forearm excluded) in every frame where the hand is seen (the box overrides a user
    would draw; the object detector then reads these boxes too)."""
    return {"box_overrides": {"hand": {k: list(map(float, b)) for k, b in enumerate(gt["hand_box"]) if b}}}


@contextmanager
def oracle_grasp_points(gt: dict):
    """Within it, no hand where the render sees none, and the pipeline's hands carry the true grasp point
    (camera frame, m: ``grasp_point_world`` through the inverse of ``T_world_camera``) instead of the one a
    user's box override gets (its centre's depth), so the contact model's 3D speed and co-motion read the
    true hand. A diagnostic: it patches
    :func:`studio.pipeline.extract.detect` for this process while it lasts."""
    import numpy as np

    from studio.transforms import invert

    ex = importlib.import_module("studio.pipeline.extract")     # the module (the package re-exports its function)

    T_camera_world = invert(np.asarray(gt["T_world_camera"], float))
    original = getattr(ex, "detect")  # noqa: B009

    def detect(run, hand_over, obj_over, parallel=True):
        det = original(run, hand_over, obj_over, parallel)
        for k, h in enumerate(det.hands):
            if not gt["hand_box"][k]:           # the hand is not seen: no hand (not the idle one)
                det.hands[k], det.hand_boxes[k] = None, None
                continue
            p = gt["grasp_point_world"][k]
            if h is not None and p is not None:
                h.grasp_point_camera = T_camera_world[:3, :3] @ np.asarray(p, float) + T_camera_world[:3, 3]
        return det

    setattr(ex, "detect", detect)       # noqa: B010 - the module's global, looked up at each call
    try:
        yield
    finally:
        setattr(ex, "detect", original)  # noqa: B010


def _extract_all(paths: list[Path], settings, advance, oracle_hand: bool = False) -> list[dict]:
    """Extract and :func:`judge` every bundle (``oracle_hand``: with the true hand, a diagnostic)."""
    from studio.io import open_bundle

    ex = importlib.import_module("studio.pipeline.extract")

    rows = []
    for p in paths:
        b = open_bundle(p)
        try:
            gt = b.ground_truth()
            if oracle_hand:
                with oracle_grasp_points(gt):
                    res = ex.extract(b, settings, annotations=oracle_hand_annotations(gt), frame_cache=False).to_json()
            else:
                res = ex.extract(b, settings, frame_cache=False).to_json()
            row = judge(res, gt)
        finally:
            b.close()
        row["bundle"] = p.name
        rows.append(row)
        advance()
    return rows


def bench_wide(demos: int = 60, out_json: str | Path | None = None, methods: dict | None = None,
               tuning: bool = False, oracle_hand: bool = False) -> dict:
    """Render (cached), extract and judge ``demos`` wide test demonstrations (``tuning``: tuning ones, seeds
    1000..); print the figures per condition. ``oracle_hand``: with the render's true hand instead of the
    hand detector's (:func:`oracle_hand_annotations`, :func:`oracle_grasp_points`): a diagnostic that
    separates the object and contact stages from the hand detector, said so in every title."""
    import json

    from rich.console import Console

    from studio.settings import PerceptionSettings

    jobs = demo_list(demos, tuning)
    split = "tuning" if tuning else "test"
    load0 = os.getloadavg()
    with _progress(f"rendering {len(jobs)} wide {split} demonstrations (cached)", total=len(jobs)) as advance:
        paths = ensure_rendered(jobs, on_done=lambda n: advance(n=n))
    load1 = os.getloadavg()
    results = {}
    for name, patch in (methods or METHODS).items():
        st = PerceptionSettings.model_validate(patch)
        with _progress(f"extracting: {name}", total=len(jobs)) as advance:
            rows = _extract_all([paths[j] for j in jobs], st, advance, oracle_hand)
        results[name] = {"rows": rows, "conditions": per_condition(rows)}
    load2 = os.getloadavg()
    con = Console(width=max(170, Console().width))
    if oracle_hand:
        con.print(f"[bold red]{ORACLE_NOTE}[/bold red]")
    for name, r in results.items():
        label = f"{name}, ORACLE HAND (diagnostic)" if oracle_hand else name
        con.print(condition_table(r["conditions"], f"{label}: {len(jobs)} wide {split} demonstrations "
                                  f"({FRAMES} frames, {WIDTH}x{HEIGHT}, seeds {jobs[0][1]}..), worst condition first"))
        fails = [f"{row['task']} seed {row['seed']} [{', '.join(row['conditions'])}]: {f}"
                 for row in r["rows"] for f in row["failures"]]
        con.print(f"[bold]{label}: {len(fails)} failure(s)[/bold]")
        for line in fails:
            con.print("  " + line, highlight=False, markup=False)
    print(f"targets over >= 60 test demos: no missed/extra windows on >= 95 %, start/end |error| median <= 1 and "
          f"worst <= {WORST_OK} frames on >= 90 %, grasp-point RMS inside contact <= 10 mm. Expected windows: the "
          "true contact windows of a grasp (lift or slide), none for a push or a pass. "
          f"Load average (1 min): {load0[0]:.1f} before rendering, {load1[0]:.1f} before extraction, "
          f"{load2[0]:.1f} after; {os.cpu_count()} cores")
    if oracle_hand:
        print(ORACLE_NOTE)
    if out_json is not None:
        Path(out_json).parent.mkdir(parents=True, exist_ok=True)
        Path(out_json).write_text(json.dumps({"oracle_hand": True, **results} if oracle_hand else results,
                                             indent=1, default=float))
        print(f"wrote {out_json}")
    return results


def condition_table(conds: list[dict], title: str):
    from rich.table import Table

    t = Table(title=title)
    for c in ("condition", "demos", "no missed/extra (>=95%)", f"ends within {WORST_OK} f (>=90%)", "missed/extra",
              "start |err| med/worst", "end |err| med/worst", "grasp-pt RMS mm (median demo)", "hand IoU",
              "object IoU"):
        t.add_column(c)

    def f(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)

    for c in conds:
        t.add_row(c["condition"], str(c["demos"]), f"{100 * c['windows_ok']:.0f} %", f"{100 * c['timing_ok']:.0f} %",
                  f"{c['missed']}/{c['extra']}", f"{f(c['start_median'])} / {f(c['start_worst'], '{:.0f}')}",
                  f"{f(c['end_median'])} / {f(c['end_worst'], '{:.0f}')}",
                  f"{f(c['traj_rms_mm'])} ({f(c['traj_median_mm'])})",
                  f(c["hand_iou"], "{:.2f}"), f(c["object_iou"], "{:.2f}"))
    return t
