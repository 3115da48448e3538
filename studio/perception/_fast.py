"""Numpy replicas kept for speed: small functions that give bit-for-bit the result of a numpy call,
without its generic overhead (axis handling, broadcasting), for hot loops over many tiny arrays.

Private to the perception package; each replica has a bit-for-bit test in ``tests/test_fast.py``. Those
of the built-in hand detector (``_mean0``, ``_cov0``, ...) still live in :mod:`studio.perception.hands`.
"""

from __future__ import annotations

import numpy as np


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors, the same operations (bit for bit) without its axis handling
    (the RANSAC plane fit calls it once per hypothesis, on one pair each time)."""
    u0, u1, u2 = u.tolist()
    v0, v1, v2 = v.tolist()
    return np.array([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0])
