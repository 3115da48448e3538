"""Shared small utilities: box IoU and clipping (one behaviour for missing boxes), the cache key, atomic
file writes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from studio.geometry.boxes import box_iou, clip_box
from studio.hashing import cache_key
from studio.io.atomic import atomic_file, write_atomic, write_json_atomic


def test_box_iou_pins_missing_boxes_to_zero():
    assert box_iou(None, [0, 0, 1, 1]) == 0.0 and box_iou([0, 0, 1, 1], None) == 0.0 and box_iou(None, None) == 0.0
    assert box_iou([0, 0, 10, 10], [0, 0, 10, 10]) == 1.0
    assert box_iou([0, 0, 10, 10], [5, 0, 15, 10]) == pytest.approx(50 / 150)
    assert box_iou([0, 0, 10, 10], [20, 20, 30, 30]) == 0.0
    assert box_iou([3, 3, 3, 3], [3, 3, 3, 3]) == 0.0                    # empty union


def test_evaluation_leaves_missing_boxes_out():
    from studio.evaluate import box_iou as eval_iou

    assert np.isnan(eval_iou(None, [0, 0, 1, 1])) and eval_iou([0, 0, 2, 2], [0, 0, 2, 2]) == 1.0


def test_clip_box():
    assert np.array_equal(clip_box([-5, 2, 200, 50], 160, 120), [0, 2, 160, 50])
    assert clip_box(None, 160, 120) is None and clip_box([1, 2, 3], 160, 120) is None
    assert clip_box([0, 0, np.nan, 5], 160, 120) is None and clip_box("box", 160, 120) is None
    assert clip_box([170, 0, 200, 10], 160, 120) is None                 # entirely outside: empty once clipped
    assert clip_box([10, 10, 10.5, 20], 160, 120) is not None            # > 0 px wide
    assert clip_box([10, 10, 10.5, 20], 160, 120, min_size_px=1.0) is None
    assert clip_box(np.array([[1.0, 2.0, 30.0, 40.0]]), 160, 120).shape == (4,)


def test_cache_key_is_stable_and_order_free():
    a = cache_key({"b": 1, "a": [1, 2]}, "x")
    assert a == cache_key({"a": [1, 2], "b": 1}, "x") and len(a) == 24
    assert a != cache_key({"a": [1, 2], "b": 2}, "x") and len(cache_key(1, length=20)) == 20
    # the session store's extraction keys of earlier versions stay valid: same digest as the old helper
    import hashlib

    h = hashlib.sha256()
    for p in (1, {"k": "v"}):
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    assert cache_key(1, {"k": "v"}) == h.hexdigest()[:24]


def test_atomic_writes_leave_the_old_file_on_failure(tmp_path):
    p = tmp_path / "sub" / "a.json"
    write_json_atomic(p, {"x": 1})
    assert json.loads(p.read_text()) == {"x": 1}
    with pytest.raises(TypeError):
        write_json_atomic(p, {"x": object()})                             # not serialisable: nothing written
    with pytest.raises(RuntimeError):
        with atomic_file(p) as f:
            f.write(b"half")
            raise RuntimeError("crash mid-write")
    assert json.loads(p.read_text()) == {"x": 1} and os.listdir(p.parent) == ["a.json"]
    write_atomic(p, "text", fsync=False)
    assert p.read_text() == "text"
    write_json_atomic(p, [1], indent=None)
    assert p.read_text() == "[1]"


def test_atomic_writes_give_the_mode_open_would(tmp_path):
    """Bundles, sessions and exports are readable by the group/others as a plain open() makes them (0644
    under umask 022), not mkstemp's 0600."""
    import os
    import stat

    from studio.io.atomic import atomic_path, file_mode

    old = os.umask(0o022)
    try:
        a = write_atomic(tmp_path / "a.json", "{}", fsync=False)
        with atomic_path(tmp_path / "b.bin") as tmp:
            tmp.write_bytes(b"x")
        for p in (a, tmp_path / "b.bin"):
            assert stat.S_IMODE(p.stat().st_mode) == 0o644 == file_mode()
    finally:
        os.umask(old)
