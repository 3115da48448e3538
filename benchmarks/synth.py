"""``studio bench synth``: rendering speed of the synthetic demonstrations at 640x480.

Prints, per task, the median over repeats of (a) the colour render alone with shadows on, (b) the
full generator per frame (colour + depth + segmentation + ground truth + PNG writes), in frames per
second, and the ratio to the 20 fps target.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TARGET_FPS = 20.0


def _render_only_fps(task: str, seed: int, n: int) -> float:
    import mujoco

    from studio.synth.render import build
    from studio.synth.tasks import TASKS, apply_state

    sc, model = build(task, seed, 640, 480)
    data = mujoco.MjData(model)
    states = TASKS[task][1](sc, model, data, max(n, 30), 30.0)
    r = mujoco.Renderer(model, 480, 640)
    try:
        t0 = time.perf_counter()
        for st in states[:n]:
            apply_state(model, data, st)
            r.update_scene(data, camera="cam")
            r.render()
        return n / (time.perf_counter() - t0)
    finally:
        r.close()


def bench_synth(repeats: int = 3, frames: int = 60) -> list[dict]:
    from rich.console import Console
    from rich.table import Table

    from studio.synth import TASKS, generate

    rows = []
    for task in TASKS:
        rgb, full = [], []
        for rep in range(repeats):
            rgb.append(_render_only_fps(task, rep, frames))
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                generate(task, os.path.join(tmp, "b"), seed=rep, frames=frames)
                full.append(frames / (time.perf_counter() - t0))
        rows.append({"task": task, "rgb_fps": float(np.median(rgb)), "generator_fps": float(np.median(full))})
    t = Table(title=f"studio bench synth: 640x480, shadows on, median of {repeats} x {frames} frames")
    for col in ("task", "colour render fps", "x target (20)", "whole generator fps"):
        t.add_column(col)
    for r in rows:
        t.add_row(r["task"], f"{r['rgb_fps']:.1f}", f"{r['rgb_fps'] / TARGET_FPS:.2f}", f"{r['generator_fps']:.1f}")
    Console(width=max(160, Console().width)).print(t)
    return rows
