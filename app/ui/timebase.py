"""The page's one time axis: demonstration frames, their seconds, and the robot plan's time at each frame.

The page has one timeline, the demonstration's frames (0 .. n-1 at the bundle's fps). The robot's plan
has its own clock (seconds from the plan's start, slower or faster than the human by the speed scaling
and the free-space motions the human never made), so it is mapped onto the frames by its anchors:

* every ``follow`` skill of the plan follows frames ``[f0, f1]`` of the demonstration during plan time
  ``[t0, t1]`` (``plan["skills"]``): frame ``f0`` is the plan's time after the gripper closed, ``f1``
  before it opens (the close / open dwells fall between frames); a dwell at a frame no follow span
  starts or ends on anchors that frame at its time;
* between anchors, and from frame 0 / to the last frame, robot time is linear in the frame (the approach
  before the first contact starts at plan time 0, the way home ends at the plan's end).

So at a frame inside a contact window the robot is where it follows that frame of the hand; the free
motions are stretched over the frames between. :func:`robot_time_at` is monotone in the frame and
:func:`frame_at_robot_time` is its inverse (used to show a plan problem's time as a frame).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def fmt_s(frame: int, fps: float) -> str:
    """A frame's time from the demonstration's start, e.g. ``"1.33 s"``."""
    return f"{frame / fps:.2f} s"


def plan_anchors(plan: dict | None, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(frames, robot times in s) of the plan's anchors, strictly increasing in both, from frame 0 at
    time 0 to the last frame at the plan's end. Empty arrays for a plan without times."""
    if not plan or not plan.get("times") or n_frames < 1:
        return np.zeros(0), np.zeros(0)
    t_end = float(np.asarray(plan["times"], float)[-1])
    pairs: list[tuple[float, float]] = []
    skills = plan.get("skills") or []
    for sk in skills:   # the spans followed first: their frames are the contact itself
        if sk.get("event") == "follow" and sk.get("frames") and isinstance(sk.get("time"), (list, tuple)):
            (f0, f1), (t0, t1) = sk["frames"], sk["time"]
            pairs += [(float(f0), float(t0)), (float(f1), float(t1))]
    followed = {f for f, _ in pairs}
    for sk in skills:   # a dwell (close / open) anchors its frame only where no follow span does
        t = sk.get("time")
        if sk.get("frame") is not None and t is not None and not isinstance(t, (list, tuple)) \
                and float(sk["frame"]) not in followed:
            pairs.append((float(sk["frame"]), float(t)))
    last = float(max(0, n_frames - 1))
    frames, times = [0.0], [0.0]
    for f, t in sorted(pairs):
        if 0.0 <= f <= last and f > frames[-1] and t > times[-1] and t <= t_end:
            frames.append(f)
            times.append(t)
    if last > frames[-1] and t_end > times[-1]:
        frames.append(last)
        times.append(t_end)
    elif last > frames[-1]:   # nothing left of the plan after the last anchor: the robot holds still
        frames.append(last)
        times.append(times[-1])
    return np.asarray(frames), np.asarray(times)


def robot_time_at(frame: float, anchors: tuple[np.ndarray, np.ndarray]) -> float:
    """The plan's time (s) shown at demonstration ``frame`` (piecewise linear between the anchors)."""
    fr, ts = anchors
    if len(fr) == 0:
        return 0.0
    if len(fr) == 1:
        return float(ts[0])
    return float(np.interp(float(frame), fr, ts))


def frame_at_robot_time(t: float, anchors: tuple[np.ndarray, np.ndarray]) -> int:
    """The demonstration frame whose robot time is ``t`` s (the first one, rounded), for plan problems."""
    fr, ts = anchors
    if len(fr) < 2:
        return 0
    keep = np.concatenate([[True], np.diff(ts) > 0])  # a flat tail (robot holding still) maps to its start
    return int(round(float(np.interp(float(t), ts[keep], fr[keep]))))


def follow_spans(plan: dict | None) -> list[tuple[int, int]]:
    """The frame spans ``[f0, f1]`` the robot follows the hand on (the plan's ``follow`` skills)."""
    out: list[tuple[int, int]] = []
    for sk in (plan or {}).get("skills") or []:
        if sk.get("event") == "follow" and sk.get("frames"):
            f0, f1 = sk["frames"]
            out.append((int(f0), int(f1)))
    return out


def clamp_frame(frame: int, n_frames: int) -> int:
    """``frame`` clipped to ``[0, n_frames - 1]`` (0 without frames)."""
    return int(np.clip(int(frame), 0, max(0, n_frames - 1)))


def step_frame(frame: int, delta: int, n_frames: int) -> int:
    """``frame + delta``, clamped (the keys' left/right step: no wrap-around)."""
    return clamp_frame(frame + int(delta), n_frames)


__all__: Sequence[str] = ["fmt_s", "plan_anchors", "robot_time_at", "frame_at_robot_time", "follow_spans",
                          "clamp_frame", "step_frame"]
