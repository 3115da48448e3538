"""Synthetic data for datasets: grasp-point paths for checking the generalisation (one noise-free
pick-and-place path, and demos of it with their own timing and measurement noise; world metres, z up;
30 fps), and folders of small rendered demonstrations for batches (:func:`render_dataset`).

The noise-free path: rest, a minimum-jerk reach to the object with a final descent, a carry on an arc
to the place, a descent, a withdraw. A demo plays it at its own speed with a smooth time warp
(``s(t) = t + a sin(pi t)``, monotone for |a| < 1/pi) and adds white noise of ``noise_m`` per axis, so
every demo's ground truth is known exactly: :func:`truth_at` of its phase ``s``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from studio.dataset.generalize import DemoPath

KEYS = np.array([[0.35, -0.25, 0.95], [0.45, -0.05, 0.82], [0.45, -0.05, 0.76], [0.55, 0.10, 0.90],
                 [0.62, 0.22, 0.77], [0.50, 0.28, 0.92]])   # rest, above the object, grasp, over the arc, place, away
KEY_S = np.array([0.0, 0.25, 0.35, 0.55, 0.72, 1.0])         # path parameter at each key pose
WINDOW_S = (0.35, 0.72)                                      # contact from the grasp to the place


def _min_jerk(x: np.ndarray) -> np.ndarray:
    return 10 * x**3 - 15 * x**4 + 6 * x**5


def truth_at(s: np.ndarray) -> np.ndarray:
    """The noise-free path at parameters ``s`` in [0, 1] (minimum-jerk between the key poses), (N, 3) m."""
    s = np.clip(np.asarray(s, float), 0.0, 1.0)
    seg = np.clip(np.searchsorted(KEY_S, s, side="right") - 1, 0, len(KEY_S) - 2)
    u = _min_jerk((s - KEY_S[seg]) / (KEY_S[seg + 1] - KEY_S[seg]))
    return KEYS[seg] + u[:, None] * (KEYS[seg + 1] - KEYS[seg])


def synthetic_demos(n: int, noise_m: float = 0.005, seed: int = 0, fps: float = 30.0
                    ) -> tuple[list[DemoPath], list[np.ndarray]]:
    """``n`` demos (each 2.4-3.2 s) and each one's phase per frame ``s`` (so its truth is ``truth_at(s)``)."""
    rng = np.random.default_rng(seed)
    demos, phases = [], []
    for i in range(n):
        frames = int(rng.uniform(2.4, 3.2) * fps)
        t = np.linspace(0.0, 1.0, frames)
        s = t + rng.uniform(-0.25, 0.25) / np.pi * np.sin(np.pi * t)
        p = truth_at(s) + rng.normal(0.0, noise_m, (frames, 3))
        win = [[int(np.searchsorted(s, WINDOW_S[0])), int(np.searchsorted(s, WINDOW_S[1]))]]
        demos.append(DemoPath(f"synthetic-{i}", p, win, fps))
        phases.append(s)
    return demos, phases


OBJECT_XYZ = np.array([0.45, -0.05, 0.74])   # where the object stands on the table (0.74 m) in the plain path
TARGET_XYZ = np.array([0.62, 0.22, 0.74])    # where it is placed


def shifted_demos(n: int, shift_m: float = 0.08, noise_m: float = 0.003, seed: int = 0
                  ) -> tuple[list[DemoPath], list[np.ndarray]]:
    """:func:`synthetic_demos` with each demo's object and target moved on the table by up to ``shift_m`` (per
    axis, x and y): the reach follows the object, the placing the target, in between the path blends (the
    object frame's origin curve), so the demos are one motion in the object's frame and scattered in the
    world. Each demo carries its ``object_xyz`` / ``target_xyz``; truth of a demo: :func:`shifted_truth`."""
    demos, phases = synthetic_demos(n, noise_m, seed)
    rng = np.random.default_rng(seed + 7919)
    out = []
    for d in demos:
        do, dp = (np.r_[rng.uniform(-shift_m, shift_m, 2), 0.0] for _ in range(2))
        o, t = OBJECT_XYZ + do, TARGET_XYZ + dp
        out.append(DemoPath(d.id, d.path + _offset(len(d.path), d.windows, do, dp), d.windows, d.fps,
                            object_xyz=o, target_xyz=t))
    return out, phases


def _offset(n: int, windows, do: np.ndarray, dp: np.ndarray, first: int = 0) -> np.ndarray:
    from studio.dataset.object_frame import origin_curve

    return origin_curve(n, windows, do, dp, first)


def shifted_truth(phase: np.ndarray, windows, object_xyz: np.ndarray, target_xyz: np.ndarray, first: int = 0
                  ) -> np.ndarray:
    """The noise-free path at ``phase`` (of frames ``first..``) with the object at ``object_xyz`` and the target
    at ``target_xyz`` (``windows``: the contact windows in those frames)."""
    return truth_at(phase) + _offset(len(phase), windows, np.asarray(object_xyz, float) - OBJECT_XYZ,
                                     np.asarray(target_xyz, float) - TARGET_XYZ, first)


def gmr_error(n: int = 5, noise_m: float = 0.005, seed: int = 0, **settings) -> dict:
    """Fit :func:`studio.dataset.generalize.generalize` on ``n`` noisy synthetic demos: the RMS (m) of the
    GMR mean against the noise-free path on the reference's clock, the Gaussians BIC chose, the RMS of the
    raw reference demo for comparison."""
    from studio.dataset.generalize import GeneralizeSettings, generalize

    demos, phases = synthetic_demos(n, noise_m, seed)
    model = generalize(demos, GeneralizeSettings(**settings))
    r = [d.id for d in demos].index(model.reference)
    truth = truth_at(phases[r])
    err = np.linalg.norm(model.mean - truth, axis=1)
    raw = np.linalg.norm(demos[r].path - truth, axis=1)
    return {"rms_m": float(np.sqrt(np.mean(err**2))), "max_m": float(err.max()), "n_components": model.n_components,
            "bic": model.bic, "raw_rms_m": float(np.sqrt(np.mean(raw**2))), "reference": model.reference,
            "mean_sigma_m": float(np.mean(np.sqrt(np.trace(model.cov, axis1=1, axis2=2) / 3)))}


def render_demo(folder: str | Path, task: str = "pick_place", seed: int = 0, frames: int = 40, width: int = 320,
                height: int = 240) -> Path:
    """A rendered synthetic demonstration at ``folder`` (``studio synth``), reused when one is already
    there and opens (rendered into a temporary folder first, so an interrupted render leaves nothing)."""
    import shutil

    from studio.errors import BundleError
    from studio.io import open_bundle
    from studio.synth import generate

    folder = Path(folder)
    if (folder / "meta.json").exists():
        try:
            open_bundle(folder).close()
            return folder
        except BundleError:
            shutil.rmtree(folder)
    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    generate(task, tmp, seed=seed, frames=frames, width=width, height=height)
    tmp.rename(folder)
    return folder


def render_dataset(folder: str | Path, n: int, task: str = "pick_place", frames: int = 40, width: int = 320,
                   height: int = 240, processes: int = 2, on_demo: Callable[[], None] | None = None) -> Path:
    """``n`` synthetic demos ``{task}-{seed:03d}`` (seeds 0..n-1) in ``folder``, rendered with
    ``processes`` processes; demos already there are kept."""
    from concurrent.futures import ProcessPoolExecutor

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(folder / f"{task}-{i:03d}", task, i, frames, width, height) for i in range(n)]
    with ProcessPoolExecutor(max_workers=max(1, processes)) as ex:
        for _ in ex.map(_render_job, jobs):
            if on_demo:
                on_demo()
    return folder


def _render_job(job: tuple) -> str:
    return str(render_demo(*job))
