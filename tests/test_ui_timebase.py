"""The page's one time axis (app/ui/timebase.py): the robot plan's time at each demonstration frame."""

from __future__ import annotations

import numpy as np

from app.ui.timebase import follow_spans, frame_at_robot_time, plan_anchors, robot_time_at, step_frame


def _plan(t_end=12.0):
    # approach 0..2 s, close at frame 20 (2.0..2.5 s), follow frames 20..50 in 2.5..6.5 s, open at frame 50
    # (6.5..7 s), home until t_end
    return {"times": list(np.linspace(0.0, t_end, 50)),
            "skills": [{"skill": 1, "event": "close", "frame": 20, "time": 2.0},
                       {"skill": 1, "event": "follow", "frames": [20, 50], "time": [2.5, 6.5], "ok": True},
                       {"skill": 1, "event": "open", "frame": 50, "time": 6.5}]}


def test_the_robot_follows_the_frames_it_follows_and_free_motions_fill_the_rest():
    a = plan_anchors(_plan(), 90)
    assert robot_time_at(0, a) == 0.0 and robot_time_at(89, a) == 12.0
    assert robot_time_at(20, a) == 2.5            # the follow span's start: the gripper closed at its frame
    assert robot_time_at(50, a) == 6.5
    assert np.isclose(robot_time_at(35, a), 2.5 + 15 / 30 * 4.0)   # linear inside the follow span
    assert np.isclose(robot_time_at(10, a), 1.25)  # the approach (and the close) stretched over frames 0..20
    # a dwell at a frame of its own (no follow span there) anchors that frame
    lone = {"times": [0.0, 10.0], "skills": [{"event": "close", "frame": 10, "time": 4.0}]}
    assert robot_time_at(10, plan_anchors(lone, 21)) == 4.0
    ts = [robot_time_at(f, a) for f in range(90)]
    assert all(b >= x for x, b in zip(ts, ts[1:])), "robot time must not go back as the frame advances"


def test_frame_at_robot_time_inverts_the_mapping():
    a = plan_anchors(_plan(), 90)
    for f in (0, 10, 20, 35, 50, 70, 89):
        assert frame_at_robot_time(robot_time_at(f, a), a) == f


def test_plans_without_anchors_or_times_and_bad_anchors():
    assert robot_time_at(5, plan_anchors(None, 10)) == 0.0
    assert robot_time_at(5, plan_anchors({"pending": True}, 10)) == 0.0
    a = plan_anchors({"times": [0.0, 3.0]}, 31)          # no skills: the plan spread over the frames
    assert np.isclose(robot_time_at(15, a), 1.5)
    # anchors out of range or going back in time are dropped, not trusted
    bad = {"times": [0.0, 4.0], "skills": [{"event": "close", "frame": 99, "time": 1.0},
                                          {"event": "follow", "frames": [5, 8], "time": [3.0, 2.0]}]}
    fr, ts = plan_anchors(bad, 11)
    assert np.all(np.diff(fr) > 0) and np.all(np.diff(ts) >= 0) and ts[-1] == 4.0


def test_follow_spans_and_frame_steps():
    assert follow_spans(_plan()) == [(20, 50)]
    assert follow_spans(None) == []
    assert step_frame(3, -10, 50) == 0 and step_frame(45, 10, 50) == 49 and step_frame(3, 1, 50) == 4
