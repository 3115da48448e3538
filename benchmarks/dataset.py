"""``studio bench dataset``: the many-demonstrations targets, printed.

1. GMR: 5 synthetic noisy demos (5 mm per axis, own timing) per seed; RMS of the GMR mean against the
   noise-free path, and the number of Gaussians BIC chose (benchmark seeds 100.., apart from the seeds
   the settings were tuned on, 0-2).
2. Batch: ``n`` short rendered demos (40 frames, 320x240, cached under ``--data``): throughput on a fresh
   output folder with 1 and with 2 local Ray workers on the first ``k`` demos, then all ``n`` in one batch
   with 2 workers: every demo in the summary, and the resident memory of the workers after each demo
   (first vs last tenth of the batch) to show it does not grow.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bench_gmr(seeds: int = 5) -> None:
    from studio.dataset.synthetic import gmr_error

    rows = [gmr_error(n=5, noise_m=0.005, seed=100 + s) for s in range(seeds)]
    rms = [r["rms_m"] * 1000 for r in rows]
    print(f"GMR from 5 noisy demos (5 mm noise), {seeds} seeds: mean path RMS error median {np.median(rms):.1f} mm "
          f"(max {max(rms):.1f}; one raw demo {np.median([r['raw_rms_m'] * 1000 for r in rows]):.1f} mm); "
          f"BIC chose {[r['n_components'] for r in rows]} Gaussians; load {_load()}")


def _batch(data: Path, out: Path, workers: int, ids: list[str] | None = None) -> dict:
    from studio.dataset.runner import run_batch

    src = data
    if ids is not None:          # a dataset of links to the first k demos
        src = out.with_name(out.name + "-src")
        shutil.rmtree(src, ignore_errors=True)
        src.mkdir(parents=True)
        for i in ids:
            (src / i).symlink_to((data / i).resolve())
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    res = run_batch(src, out, workers=workers)
    return {"res": res, "wall_s": time.perf_counter() - t0}


def _memory(out: Path) -> dict:
    """Resident memory of the Ray workers after each demo (``OUT/run.json``, in the order the demos finished):
    per worker process its first and last figure and the slope of a line through them all (MB per demo)."""
    import json

    runs = sorted((r for r in json.loads((out / "run.json").read_text())["demos"].values()
                   if r.get("rss_mb") and not r.get("cached")), key=lambda r: r.get("finished", 0))
    by_pid: dict = {}
    for r in runs:
        by_pid.setdefault(r["pid"], []).append(float(r["rss_mb"]))
    workers = {}
    for pid, rss in by_pid.items():
        slope = float(np.polyfit(np.arange(len(rss)), rss, 1)[0]) if len(rss) >= 3 else float("nan")
        tail = rss[len(rss) // 2:]
        tslope = float(np.polyfit(np.arange(len(tail)), tail, 1)[0]) if len(tail) >= 3 else float("nan")
        workers[pid] = {"demos": len(rss), "first_mb": rss[0], "last_mb": rss[-1], "peak_mb": max(rss),
                        "mb_per_demo": slope, "mb_per_demo_second_half": tslope}
    return workers


def _print_memory(out: Path) -> None:
    for pid, w in _memory(out).items():
        print(f"  worker pid {pid}: {w['demos']} demos, RSS after its first {w['first_mb']:.0f} MB, after its last "
              f"{w['last_mb']:.0f} MB, peak {w['peak_mb']:.0f} MB; growth {w['mb_per_demo']:+.1f} MB/demo over all, "
              f"{w['mb_per_demo_second_half']:+.1f} MB/demo over its second half")


def bench_dataset(n: int = 250, k: int = 16, data: str = "out/bench", seeds: int = 5) -> None:
    """Print the GMR figures, then the batch figures (see the module docstring); ``k`` = 0 skips the
    throughput runs (meaningless on a loaded machine)."""
    from studio.dataset.synthetic import render_dataset

    bench_gmr(seeds)
    folder = Path(data) / "dataset-pick_place-40f-320x240"
    t0 = time.perf_counter()
    render_dataset(folder, n, processes=2)
    print(f"{n} demos ready in {folder} ({time.perf_counter() - t0:.0f} s; cached for the next run)")
    ids = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))[:n]
    work = Path(data) / "dataset-batch"
    per = {}
    for w in (1, 2) if k > 0 else ():
        r = _batch(folder, work / f"w{w}", w, ids[:k])
        per[w] = r["res"].run["jobs"] / r["res"].run["jobs_s"]
        print(f"{k} demos, {w} worker(s): {r['res'].run['jobs_s']:.1f} s, {per[w]:.3f} demos/s; load {_load()}")
    if per:
        print(f"throughput 2 workers / 1 worker: {per[2] / per[1]:.2f}x (target >= 1.7x)")
    r = _batch(folder, work / "all", 2, ids)
    c = r["res"].summary["counts"]
    print(f"{n} demos, 2 workers: {r['wall_s']:.0f} s ({r['res'].run['demos_per_s']:.3f} demos/s); in the summary "
          f"{c['demos']}, processed {c['ok']}, errors {c['errors']}, simulated successfully {c['success']}; "
          f"load {_load()}")
    print("memory of the Ray workers (RSS after each demo, psutil):")
    _print_memory(work / "all")
