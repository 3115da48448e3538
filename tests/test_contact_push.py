"""Push or slide: an open hand pushes an object only away from itself (``push_alignment``), so an object
taken sideways, towards the hand or from above was held (a slide, a grasp with a window); and a box-model
hold on a part (a handle) keeps its ends round a shorter 3D candidate (``_part_hold``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from studio.perception.contact import ContactSettings, contacts_3d
from studio.perception.contact.decide import _part_hold, kind_of
from studio.perception.contact.motion import push_alignment
from tests.test_contact3d import _demo

UP = np.array([0.0, -1.0, 0.0])          # camera y points down in the image: the table's normal is -y


def _moves(hand_offset, direction, n=60, s=20, e=40):
    """Hand and object points (camera frame, m): the object moves 15 cm along ``direction`` (in the table
    plane) over frames s..e, the hand with it at ``hand_offset`` from it."""
    t = np.clip((np.arange(n) - s) / (e - s), 0, 1)[:, None]
    obj = np.array([0.0, 0.0, 0.9]) + 0.15 * t * np.asarray(direction, float)
    return obj + np.asarray(hand_offset, float), obj


def test_a_push_moves_the_object_away_from_the_hand():
    hand, obj = _moves([-0.06, -0.03, 0.0], [1.0, 0.0, 0.0])       # the hand behind it, a little above
    assert push_alignment(hand, obj, UP, 20, 40, 0.02) == pytest.approx(1.0, abs=1e-6)


def test_sideways_towards_the_hand_or_from_above_is_not_a_push():
    hand, obj = _moves([-0.06, 0.0, 0.0], [0.0, 0.0, 1.0])         # taken sideways
    assert abs(push_alignment(hand, obj, UP, 20, 40, 0.02)) < 1e-6
    hand, obj = _moves([-0.06, 0.0, 0.0], [-1.0, 0.0, 0.0])        # pulled towards the hand
    assert push_alignment(hand, obj, UP, 20, 40, 0.02) == pytest.approx(-1.0, abs=1e-6)
    hand, obj = _moves([0.005, -0.05, 0.0], [1.0, 0.0, 0.0])       # the hand right over it (5 mm off)
    assert push_alignment(hand, obj, UP, 20, 40, 0.02) < 0.3


def test_alignment_is_unknown_without_a_table_or_without_motion():
    hand, obj = _moves([-0.06, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert np.isnan(push_alignment(hand, obj, None, 20, 40, 0.02))
    still = np.repeat(obj[:1], len(obj), axis=0)
    assert np.isnan(push_alignment(hand, still, UP, 20, 40, 0.02))


def test_a_slide_that_is_not_a_push_is_a_grasp_whatever_the_visible_enclosure():
    st = ContactSettings()
    slid = {"touching": 1.0, "min_gap_m": 0.002, "comotion": 0.95, "moved_m": 0.2, "rise_m": 0.0, "closing": 0.0,
            "enclosure": 0.05}
    assert kind_of(slid, st) == "push"                              # unknown direction: one side touched
    assert kind_of(slid | {"ahead": 0.95}, st) == "push"            # moved away from the hand
    assert kind_of(slid | {"ahead": -0.6}, st) == "grasp"           # taken towards the hand: held
    assert kind_of(slid | {"ahead": 0.1}, st) == "grasp"            # sideways, or from above


def test_the_demo_slid_sideways_with_a_table_plane_is_a_grasp_window():
    inp = _demo(lift=False)                 # slid along x with the hand in front of it (camera z): sideways
    inp = dataclasses.replace(inp, proximity=dataclasses.replace(inp.proximity, up=UP))
    wins, sig, _ = contacts_3d(inp, ContactSettings())
    assert [c["kind"] for c in sig["contacts"]] == ["grasp"] and len(wins) == 1, sig["contacts"]
    # the same hand 6 cm behind the object along the motion: a push, no window
    hand = np.asarray(inp.hand_points, float) + [-0.06, 0.0, -0.02]
    pushed = dataclasses.replace(inp, hand_points=[list(p) for p in hand])
    wins, sig, _ = contacts_3d(pushed, ContactSettings())
    assert wins == [] and [c["kind"] for c in sig["contacts"]] == ["push"], sig["contacts"]


def test_a_hold_on_a_part_keeps_its_ends_round_a_shorter_candidate():
    assert _part_hold([31, 46], [29, 67], ["part"])                 # the lid turned up out of the mask
    assert _part_hold([31, 46], [29, 67], ["hidden"])
    assert not _part_hold([31, 46], [29, 67], ["enclosing"])        # a grasp read from the hand's size
    assert not _part_hold([25, 46], [29, 67], ["part"])             # the touch began before the hold
    assert not _part_hold([31, 46], [29, 67], ["part", "size"])
