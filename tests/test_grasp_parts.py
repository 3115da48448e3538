"""The object's cluster keeps the parts the depth does not join to it (a lid's bar handle on thin posts),
and a box standing on a riser whose sides went out with the vertical planes is still the object."""

from __future__ import annotations

import numpy as np

from studio.grasps.segment import attached_parts, euclidean_clusters, segment_object
from studio.perception.geometry import TablePlane

TABLE_Z = 0.75
STEP = 0.005


def _plane(x0, x1, y0, y1, z, step=STEP) -> np.ndarray:
    x, y = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def _bar(x, y0, y1, z, step=STEP) -> np.ndarray:
    """A horizontal bar along y (a handle seen from above: its top line and its two flanks)."""
    y = np.arange(y0, y1 + 1e-9, step)
    return np.concatenate([np.stack([np.full(y.size, x + dx), y, np.full(y.size, z)], 1) for dx in (-0.005, 0, 0.005)])


def _table() -> TablePlane:
    return TablePlane(normal=np.array([0.0, 0.0, 1.0]), d=-TABLE_Z, height=TABLE_Z, inlier_fraction=0.5)


def test_a_handle_floating_over_the_lid_is_part_of_the_object_a_hand_is_not():
    lid = _plane(-0.1, 0.1, -0.08, 0.08, TABLE_Z + 0.1)              # the lid's top (the box's sides lost)
    handle = _bar(0.06, -0.04, 0.04, TABLE_Z + 0.1 + 0.032)          # 3.2 cm above it: posts not seen
    hand = _plane(-0.05, 0.0, -0.03, 0.03, TABLE_Z + 0.1 + 0.09)      # a hand 9 cm over the lid
    beside = _bar(0.16, -0.04, 0.04, TABLE_Z + 0.12)                 # something floating beside the box
    pts = np.concatenate([lid, handle, hand, beside])
    kind = np.repeat([0, 1, 2, 3], [len(lid), len(handle), len(hand), len(beside)])
    labels, k = euclidean_clusters(pts, 0.012)
    lab = int(np.bincount(labels[kind == 0]).argmax())
    heights = pts[:, 2] - TABLE_Z
    parts = attached_parts(pts, labels, k, lab, heights)
    got = {int(np.bincount(kind[labels == p]).argmax()) for p in parts}
    assert got == {1}, got                    # the handle only: not the hand (too high), not the bar beside
    # through segment_object: the handle's points are in the object's cluster, so a grasp can find it
    pix = np.zeros((len(pts), 2))
    seg = segment_object(pts, pix, [-1, -1, 1, 1], np.array([0.0, -0.6, 1.4]), _table())
    assert seg.cluster is not None
    top = seg.cluster.points[:, 2].max() - TABLE_Z
    assert abs(top - 0.132) < 0.003, top
    assert not np.any(np.isclose(seg.cluster.points[:, 2], TABLE_Z + 0.19))     # the hand stays out


def test_the_touched_cluster_wins_over_a_riser_below_it():
    """A box on a 10 cm riser seen from above: its sides are vertical planes removed as walls, so what is left
    is the lid (hovering 21 cm over the table) and the riser's top rim (lower, so less of a 'hovering hand'
    to the support rule). The demonstrated contact point over the lid decides."""
    riser_rim = np.concatenate([_plane(-0.16, 0.16, -0.135, -0.11, TABLE_Z + 0.1),
                                _plane(0.13, 0.16, -0.11, 0.135, TABLE_Z + 0.1)])
    lid = _plane(-0.12, 0.12, -0.1, 0.1, TABLE_Z + 0.23)
    pts = np.concatenate([riser_rim, lid])
    pix = np.zeros((len(pts), 2))
    cam = np.array([0.0, -0.6, 1.6])
    untouched = segment_object(pts, pix, [-1, -1, 1, 1], cam, _table())
    assert untouched.cluster is not None and untouched.cluster.points[:, 2].max() < TABLE_Z + 0.11   # the cause
    seg = segment_object(pts, pix, [-1, -1, 1, 1], cam, _table(), touched=np.array([0.05, 0.0, TABLE_Z + 0.27]))
    assert seg.cluster is not None
    assert np.allclose(seg.cluster.points[:, 2], TABLE_Z + 0.23)


def test_the_table_is_the_plane_the_object_stands_on_not_the_floor():
    """A far camera sees more floor (z = 0) than table (z = 0.75): the lowest plane is the floor, and with it
    as the 'table' the table top stayed in the crop and joined the object's cluster (its extent tripled)."""
    from studio.grasps.segment import find_table

    floor = _plane(-1.0, 1.0, -1.0, 1.0, 0.0, step=0.04)
    table = _plane(-0.3, 0.3, -0.3, 0.3, TABLE_Z, step=0.02)
    cube = _plane(-0.03, 0.03, -0.03, 0.03, TABLE_Z + 0.06)
    frame = np.concatenate([floor, table, cube])
    assert len(floor) > 2 * len(table)
    assert find_table(frame, min_fraction=0.1).height < 0.01                    # the cause: the floor
    crop = np.concatenate([cube, _plane(-0.06, 0.06, -0.06, 0.06, TABLE_Z)])   # the object and table round it
    got = find_table(frame, min_fraction=0.1, support_z=float(np.percentile(crop[:, 2], 5)))
    assert got is not None and abs(got.height - TABLE_Z) < 0.005
