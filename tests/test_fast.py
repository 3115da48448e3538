"""The numpy replicas of :mod:`studio.perception._fast` give numpy's result bit for bit."""

from __future__ import annotations

import numpy as np


def test_plane_fit_cross_product_is_numpys_bit_for_bit():
    from studio.perception._fast import cross3
    from studio.perception.geometry import _cross3

    assert _cross3 is cross3                      # the old private name is the same function
    rng = np.random.default_rng(0)
    for _ in range(2000):
        u, v = rng.normal(size=3) * 10 ** rng.uniform(-3, 3), rng.normal(size=3)
        assert np.array_equal(cross3(u, v), np.cross(u, v))
