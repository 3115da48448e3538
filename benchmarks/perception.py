"""``studio bench perception``: extraction against ground truth on synthetic demonstrations.

For each task and seed 0..N-1 (640x480, rendered once into ``--data`` and reused), runs the default
pipeline and the thesis baseline (hand-box centre lifted with depth, overlap rule without refinement),
then prints per task: contact window start/end errors (median and worst |frames|), trajectory RMS inside
the true contact windows (mm), hand/object box IoU, tag figures, and throughput.

Throughput: fps = frames / wall seconds of one :func:`studio.pipeline.extract` call; ``cpu ms/frame`` =
CPU seconds of the same call / frames, this process's plus the worker process's (the figure to trust on a
loaded machine). The worker process (:func:`studio.pipeline.start_workers`, as the server starts it) is
started and warm before the runs. Three cases, each the median over the seeds (>= 3 runs):

- cached frames -- **the throughput target (>= 150 frames/s) is checked on this column**: decoded frames,
  as they come from a camera or a recording, or from the decoded-frame cache that ingest fills (``studio
  synth``, ``studio import``, an upload to the server); a new bundle object, all stages recomputed (fresh
  stage cache);
- first: the cost of a bundle copied in by hand (an empty decoded-frame cache): PNG decoding (~10.5 ms of
  CPU per 640x480 colour + depth frame) + writing the frame cache + all stages;
- again: the same bundle object, frames in memory, all stages recomputed.

``edit ms``: re-extraction after a contact-threshold change with the stage cache filled (a browser edit).
The load average (``os.getloadavg``) before and after is printed with the table.

``--wide``: per-condition figures on the wide synthetic distribution's test seeds instead
(:mod:`benchmarks.wide`).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS = ("pick_place", "box_open", "tongs")
TARGETS = {"window_median": 1, "window_worst": 3, "traj_hand_mm": 10.0, "traj_tongs_mm": 3.0, "fps": 150}


def ensure_bundle(path: str | Path, task: str, seed: int, frames: int) -> Path:
    """The benchmark demonstration at ``path``, rendered first when it is missing or invalid (~20 s)."""
    from studio.io import open_bundle
    from studio.synth import generate

    p = Path(path)
    try:
        open_bundle(p)
    except Exception:
        print(f"rendering {p} ...", flush=True)
        generate(task, p, seed=seed, frames=frames)
    return p


def ensure_bundles(data: str | Path, seeds: int, frames: int, tasks=TASKS) -> dict[tuple[str, int], Path]:
    """Render the benchmark demonstrations that are not in ``data`` yet."""
    return {(task, seed): ensure_bundle(Path(data) / f"{task}_{seed}_{frames}", task, seed, frames)
            for task in tasks for seed in range(seeds)}


CACHED_REPEATS = 3      # runs per bundle of the target's figure (cached frames); the median is reported


def _timed(fn) -> tuple[float, float]:
    """(wall s, CPU s of this process and its finished or waiting children, i.e. the worker) of ``fn()``,
    with every in-process memo emptied first (the lid tracking's, the hinge fits': they are for edits, and
    a run timed as recomputing its stages must not find them)."""
    import resource

    from studio.memo import clear_all

    clear_all()

    def cpu() -> float:
        s, c = resource.getrusage(resource.RUSAGE_SELF), _worker_cpu()
        return s.ru_utime + s.ru_stime + c

    t0, c0 = time.perf_counter(), cpu()
    fn()
    return time.perf_counter() - t0, cpu() - c0


def _worker_cpu() -> float:
    """CPU seconds used so far by the pipeline's worker process (0 without one)."""
    from studio.pipeline import worker_pids

    total = 0.0
    for pid in worker_pids():
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return total


def _run(bundle_path: Path, settings):
    from studio.evaluate import evaluate
    from studio.io import open_bundle
    from studio.pipeline import StageCache, extract

    frames_dir = Path(tempfile.mkdtemp(prefix="studio-bench-frames-"))
    stages_dir = Path(tempfile.mkdtemp(prefix="studio-bench-stages-"))
    old = os.environ.get("STUDIO_FRAME_CACHE")
    os.environ["STUDIO_FRAME_CACHE"] = str(frames_dir)     # empty: the first run decodes every PNG
    try:
        b = open_bundle(bundle_path)
        n = len(b)
        res = {}
        first = _timed(lambda: res.setdefault("r", extract(b, settings, cache=StageCache(stages_dir))))
        runs, b2 = [], None
        for _ in range(CACHED_REPEATS):                      # a later session: frames from the cache
            if b2 is not None:
                b2.close()
            b2 = open_bundle(bundle_path)
            runs.append(_timed(lambda: extract(b2, settings, cache=StageCache())))
        cached = sorted(runs)[len(runs) // 2]                # the median run (by wall time)
        again = _timed(lambda: extract(b2, settings, cache=StageCache(), preload_frames=False))
        edit_st = settings.model_copy(update={"contact": settings.contact.model_copy(
            update={"threshold": min(0.95, settings.contact.threshold + 0.05)})})
        t0 = time.perf_counter()        # an edit: the stage cache and the memos as the earlier runs left them
        extract(b2, edit_st, cache=StageCache(stages_dir), preload_frames=False)
        edit = (time.perf_counter() - t0, 0.0)
        b.close()
        b2.close()
    finally:
        if old is None:
            os.environ.pop("STUDIO_FRAME_CACHE", None)
        else:
            os.environ["STUDIO_FRAME_CACHE"] = old
        shutil.rmtree(frames_dir, ignore_errors=True)
        shutil.rmtree(stages_dir, ignore_errors=True)
    ev = evaluate(res["r"].to_json(), b.ground_truth())
    for name, (wall, cpu) in (("first", first), ("cached", cached), ("again", again)):
        ev[f"fps_{name}"] = n / wall
        ev[f"cpu_ms_{name}"] = 1000 * cpu / n
    ev["edit_ms"] = 1000 * edit[0]
    return ev


def _summary(rows: list[dict]) -> dict:
    errs = [abs(e) for r in rows for e in r["window_start_errors"] + r["window_end_errors"]]
    missed = sum(r["windows_missed"] for r in rows)
    extra = sum(max(0, r["windows_found"] - r["windows_true"]) for r in rows)
    traj = [r["trajectory_rms_m"] for r in rows if r["trajectory_rms_m"] is not None]

    def med(key):
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(np.median(v)) if v else None

    return {"window_median": float(np.median(errs)) if errs else None, "window_worst": max(errs) if errs else None,
            "missed": missed, "extra": extra, "traj_rms_mm": 1000 * float(np.sqrt(np.mean(np.square(traj)))) if traj else None,
            "hand_iou": med("hand_box_iou_median"), "object_iou": med("object_box_iou_median"),
            "tag_rate": med("tag_detection_rate"), "tag_rate_partly": med("tag_detection_rate_partly_hidden"),
            "tag_rot": med("tag_rotation_error_median_rad"),
            "tag_pos_mm": None if med("tag_position_error_median_m") is None else 1000 * med("tag_position_error_median_m"),
            **{k: med(k) for k in ("fps_first", "fps_cached", "fps_again", "cpu_ms_first", "cpu_ms_cached",
                                   "cpu_ms_again", "edit_ms")}}


def bench_perception(seeds: int = 5, frames: int = 150, data: str | Path = "out/bench", tasks=TASKS,
                     wide: bool = False, demos: int = 60, tuning: bool = False, oracle_hand: bool = False) -> dict:
    """The figures above on the default seeds, or with ``wide`` the per-condition figures on ``demos`` wide
    test demonstrations (``tuning``: tuning demonstrations; ``oracle_hand``: with the render's true hand, a
    diagnostic; :mod:`benchmarks.wide`; its rows go to ``data``/wide_perception.json, or
    wide_perception_tuning.json, ``_oracle_hand`` added for the diagnostic)."""
    if wide:
        from benchmarks.wide import bench_wide

        name = ("wide_perception_tuning" if tuning else "wide_perception") + ("_oracle_hand" if oracle_hand else "")
        return bench_wide(demos, out_json=Path(data) / f"{name}.json", tuning=tuning, oracle_hand=oracle_hand)
    from rich.console import Console
    from rich.table import Table

    from studio.settings import PerceptionSettings

    from studio.pipeline import start_workers

    bundles = ensure_bundles(data, seeds, frames, tasks)
    workers = start_workers(wait=True)      # as the server does: the worker process is up before any upload
    default = PerceptionSettings()
    thesis = PerceptionSettings.model_validate({"contact": {"refine": "none", "max_gap_m": 0.0},
                                                "trajectory": {"point": "box_center"}})
    results: dict[str, dict] = {}
    load_before = os.getloadavg()
    for name, st in (("studio", default), ("thesis baseline", thesis)):
        for task in tasks:
            rows = [_run(bundles[(task, s)], st) for s in range(seeds)]
            results[f"{task} / {name}"] = _summary(rows)
            results[f"{task} / {name}"]["fps_cached_per_seed"] = [round(r["fps_cached"]) for r in rows]
    t = Table(title=f"studio bench perception: {seeds} seeds x {frames} frames at 640x480, medians over seeds")
    cols = ["task / method", "window |err| median (<=1)", "worst (<=3)", "missed/extra", "traj RMS mm",
            "hand IoU", "object IoU", "tags found (in view / partly hidden)", "tag rot rad", "tag pos mm",
            "fps cached frames, target >= 150 (cpu ms/f)", "fps first: PNG decoding too (cpu ms/f)",
            "fps again (cpu ms/f)", "edit ms"]
    for c in cols:
        t.add_column(c)

    def f(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)

    for name, r in results.items():
        t.add_row(name, f(r["window_median"]), f(r["window_worst"], "{:.0f}"), f"{r['missed']}/{r['extra']}",
                  f(r["traj_rms_mm"]), f(r["hand_iou"], "{:.2f}"), f(r["object_iou"], "{:.2f}"),
                  f"{f(r['tag_rate'], '{:.3f}')} / {f(r['tag_rate_partly'], '{:.3f}')}", f(r["tag_rot"], "{:.4f}"), f(r["tag_pos_mm"], "{:.2f}"),
                  *[f"{f(r[f'fps_{c}'], '{:.0f}')} ({f(r[f'cpu_ms_{c}'])})" for c in ("cached", "first", "again")],
                  f(r["edit_ms"], "{:.0f}"))
    Console(width=max(160, Console().width)).print(t)
    print(f"targets: window median <= {TARGETS['window_median']}, worst <= {TARGETS['window_worst']} frames; "
          f"trajectory RMS <= {TARGETS['traj_hand_mm']} mm (hand), <= {TARGETS['traj_tongs_mm']} mm (tongs); "
          f">= {TARGETS['fps']} frames/s on cached frames (decoded frames, as from a camera or after ingest); "
          "tags of >= 20 px in view found in 100 % of frames")
    print("fps on cached frames per seed: " + "; ".join(
        f"{name}: {', '.join(map(str, r['fps_cached_per_seed']))}" for name, r in results.items()))
    la, lb = load_before, os.getloadavg()
    print(f"fps = frames / wall seconds of extract(); cpu ms/f = CPU (this process + the worker process"
          f"{'' if workers else ': not running'}) / frames; {os.cpu_count()} cores, "
          f"load average {la[0]:.1f} before, {lb[0]:.1f} after (wall figures shrink with the load, CPU ones do not). "
          f"cached frames = decoded frames (the target's column; median of {CACHED_REPEATS} runs per bundle), "
          "stages recomputed; first = the cost of a bundle "
          "copied in by hand: PNG decoding + all stages; again = frames in memory, stages recomputed; "
          "edit = contact-threshold change, stage cache filled")
    return results
