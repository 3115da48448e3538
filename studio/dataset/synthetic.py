"""Synthetic grasp-point paths for checking the generalisation: one noise-free pick-and-place path, and
demos of it with their own timing and measurement noise (world metres, z up; 30 fps).

The noise-free path: rest, a minimum-jerk reach to the object with a final descent, a carry on an arc
to the place, a descent, a withdraw. A demo plays it at its own speed with a smooth time warp
(``s(t) = t + a sin(pi t)``, monotone for |a| < 1/pi) and adds white noise of ``noise_m`` per axis, so
every demo's ground truth is known exactly: :func:`truth_at` of its phase ``s``.
"""

from __future__ import annotations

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
