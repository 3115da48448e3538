"""The hand's motion in a wide demonstration: grasp (lift or slide), push, pass over, or open a box.

Kinematic and exact as in :mod:`studio.synth.tasks`: fingers close until MuJoCo's signed distance says
they touch (:func:`studio.synth.tasks._close_to_contact`); a push moves the open hand until it touches the
object's back (bisection on the same distance) and then both move together; a pass keeps the hand above
the object and is checked to never come within 1 cm of it. The hand comes from ``layout.side``. After
posing, the camera is placed (:func:`studio.synth.wide.place_camera`) so that it sees the interaction.

World frame z up, metres, radians. Hand frame: x along the fingers, z out of the back of the hand.
"""

from __future__ import annotations

import numpy as np

from studio.synth.conditions import Conditions
from studio.synth.mjutil import min_distance
from studio.synth.motion import Phase, Timeline, interp_pose, min_jerk
from studio.synth.scene import SceneSpec
from studio.synth.tasks import (FrameState, _BEFORE, _SkillPoses, _away, _close_to_contact, _geoms_of,
                                _grasp_phases, _obj_geoms, _skill_pose, apply_state, box_script)
from studio.synth.wide import Layout, place_camera, pose_xy
from studio.transforms import invert, make_T, rot_y, rot_z

_FINGERS = ["index", "middle", "ring", "little", "thumb"]
_RELAXED = {"index": 0.08, "middle": 0.1, "ring": 0.12, "little": 0.14, "thumb": 0.05}


def _xy3(v: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.array([v[0], v[1], z])


def _heading(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


def _start_pose(sc: SceneSpec, near: np.ndarray, side: np.ndarray, top_z: float) -> np.ndarray:
    """Where the hand waits before and after: towards ``side`` of ``near`` (world xyz), raised (and at least
    10 cm above the object's top ``top_z``, so that it never starts inside a large object), palm down,
    fingers pointing at the workspace."""
    rng = sc.rng
    perp = np.array([-side[1], side[0]])
    p = near + _xy3(side * rng.uniform(0.22, 0.3) + perp * rng.uniform(-0.08, 0.08), rng.uniform(0.16, 0.24))
    p[2] = max(p[2], top_z + 0.10)
    return make_T(rot_z(_heading(-side) + rng.uniform(-0.3, 0.3)) @ rot_y(rng.uniform(-0.25, 0.05)), p)


def _seated(model, data, T: np.ndarray, T0: np.ndarray, hand, joints: dict) -> np.ndarray:
    """``T`` raised until the open hand no longer sinks into the object at ``T0`` (a top far wider than the
    hand: the fingers rest on it instead of passing through); unchanged when it does not."""
    geoms = [g for g in _geoms_of(model, f"{hand.body}_") if model.geom(g).name != f"{hand.body}_forearm"]
    obj = _obj_geoms(model, "object")

    def dist(dz: float) -> float:
        Tz = T.copy()
        Tz[2, 3] += dz
        apply_state(model, data, FrameState({hand.body: Tz, "object": T0}, joints))
        return min_distance(model, data, geoms, obj, distmax=0.05)

    if dist(0.0) > -0.002:
        return T
    lo, hi = 0.0, 0.2
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if dist(mid) <= -0.0002 else (lo, mid)
    out = T.copy()
    out[2, 3] += hi
    return out


def _holding(model, data, T: np.ndarray, T0: np.ndarray, hand, closed: dict) -> tuple[np.ndarray, dict]:
    """The closed hand touches the object (signed distance <= the contact distance): else (fingers that curled
    through a part of a large object and out again) each finger stops at its first touch found by scanning
    its curl, and when none touches the hand moves 2 mm at a time towards the object (palm side) until it does."""
    from studio.synth.tasks import CONTACT_DISTANCE

    geoms = [g for g in _geoms_of(model, f"{hand.body}_") if model.geom(g).name != f"{hand.body}_forearm"]
    obj = _obj_geoms(model, "object")

    def dist(Th, joints, gs=geoms) -> float:
        apply_state(model, data, FrameState({hand.body: Th, "object": T0}, joints))
        return min_distance(model, data, gs, obj, distmax=0.05)

    if dist(T, closed) <= CONTACT_DISTANCE:
        return T, closed
    curls = {}
    for f in _FINGERS:
        fg = _geoms_of(model, f"{hand.body}_{f}_g")
        touch = [c for c in np.linspace(0, 1, 41) if dist(T, hand.finger_angles({f: c}), fg) <= 0]
        curls[f] = float(touch[0]) if touch else 0.8
    closed = hand.finger_angles(curls)
    step = T[:3, :3] @ np.array([0.0, 0.0, -0.002])           # towards the palm side
    for _ in range(40):
        if dist(T, closed) <= CONTACT_DISTANCE:
            break
        T = T.copy()
        T[:3, 3] += step
    return T, closed


def _grasp_pose(sc: SceneSpec, obj: dict, T0: np.ndarray, side: np.ndarray) -> np.ndarray:
    """The hand's world pose holding the object at ``T0``: palm on top (``top``) or against its side (``side``)."""
    rng, hand = sc.rng, sc.hand
    a = -side                                                      # the hand moves towards the object along a
    if obj["grasp"] == "top":
        R = rot_z(_heading(a) + rng.uniform(-0.2, 0.2)) @ rot_y(rng.uniform(-0.15, 0.05))
        ap = T0[:3, 3] + [0.0, 0.0, max(obj["height"] - 0.018, 0.45 * obj["height"])]
        return make_T(R, ap - R @ hand.aperture_H)     # seated by the caller (:func:`_seated`)
    # side grasp of a right hand, thumb up: fingers along a (turned about the object's axis), palm facing
    # R_z(+90 deg) a, fingers tilted down by beta so the forearm rises behind the hand
    x = _xy3(np.array([np.cos(_heading(a) + rng.uniform(-0.35, 0.35)), np.sin(_heading(a) + rng.uniform(-0.35, 0.35))]))
    x /= np.linalg.norm(x)
    y = np.array([0.0, 0.0, 1.0])
    z = np.cross(x, y)
    beta = rng.uniform(np.radians(10), np.radians(35))
    c, s = np.cos(beta), np.sin(beta)                                # turn about z: fingers down, thumb forward
    x, y = c * x - s * y, s * x + c * y
    R = np.stack([x, y, z], axis=1)
    s_ = hand.scale
    axis_pt = T0[:3, 3] + [0.0, 0.0, obj["grasp_height"]]
    in_hand = np.array([0.035 * s_, 0.0, -(0.0155 * s_ + obj["radius"] + 0.001)])
    return make_T(R, axis_pt - R @ in_hand)


def _push_pose(sc: SceneSpec, model, data, base: dict, T0: np.ndarray, push: np.ndarray) -> np.ndarray:
    """The open hand just touching the object's back (seen along the unit xy push direction ``push``): fingers
    pointing down, tilted forward, palm facing ``push``; found by bisection on the signed distance."""
    rng, hand = sc.rng, sc.hand
    t = rng.uniform(np.radians(20), np.radians(40))
    p3 = _xy3(push)
    x = np.array([0.0, 0.0, -np.cos(t)]) + np.sin(t) * p3
    z = -(p3 - (p3 @ x) * x)
    z /= np.linalg.norm(z)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    tip = 0.145 * hand.scale
    h = T0[2, 3] + 0.008 + tip * np.cos(t)
    hand_geoms = [g for g in _geoms_of(model, f"{hand.body}_") if model.geom(g).name != f"{hand.body}_forearm"]
    obj = _obj_geoms(model, "object")
    joints = hand.finger_angles(_RELAXED)

    def at(b: float) -> np.ndarray:
        return make_T(R, _xy3(T0[:2, 3] - b * push - tip * np.sin(t) * push, h))

    def dist(b: float) -> float:
        apply_state(model, data, FrameState({**base, hand.body: at(b), "object": T0}, joints))
        return min_distance(model, data, hand_geoms, obj, distmax=0.5)

    lo, hi = -0.1, 0.5                         # b: how far the fingertips stand behind the object's centre
    if dist(lo) > 0:
        lo = -0.25
    for _ in range(22):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if dist(mid) <= 0 else (lo, mid)
    if dist(lo) > 0:                           # no contact at -0.1 (a thin object): come from behind, 1 cm steps
        bs = np.arange(0.5, -0.3, -0.01)
        first = next((k for k, b in enumerate(bs) if dist(b) <= 0), None)
        if first is not None and first > 0:
            lo, hi = float(bs[first]), float(bs[first - 1])
            for _ in range(16):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if dist(mid) <= 0 else (lo, mid)
    return at(lo)                              # just touching (signed distance <= 0)


def _moves(sc: SceneSpec, n: int, fps: float, T0, T1, T_grasp, poses: _SkillPoses, opened, closed,
           lift: float, move: str) -> list[FrameState]:
    """Per frame: the shared grasp-skill phases, and ``move``: hand and object together from T0 to T1 (the
    object's world poses) along an arc ``lift`` m high (0: along the table)."""
    tl = Timeline(_grasp_phases(sc.rng, move), n, fps)
    T_obj_hand = invert(T0) @ T_grasp
    T_place = T1 @ T_obj_hand
    states = []
    for k in range(n):
        name, s = tl.at(k)
        T_obj = T0 if name in _BEFORE else T1
        if name == move:
            m = float(min_jerk(s))
            T = interp_pose(T_grasp, T_place, m)
            T[2, 3] += lift * np.sin(np.pi * m) ** 0.8
            T_obj, joints = T @ invert(T_obj_hand), closed
        else:
            T, joints = _skill_pose(name, s, poses, opened, closed)
        states.append(FrameState({sc.hand.body: T, "object": T_obj}, dict(joints), name))
    _timeline(sc, tl)
    return states


def _timeline(sc: SceneSpec, tl: Timeline) -> None:
    sc.info["timeline"] = {p.name: [round(float(a), 4), round(float(a + p.duration), 4)]
                           for p, a in zip(tl.phases, tl.starts[:-1], strict=True)}


def _grasp_or_push(sc, model, data, n, fps, c: Conditions, lay: Layout, obj: dict,
                   extra: float = 0.0) -> list[FrameState]:
    """Grasp (lift or slide) or push; ``extra`` m raises the start and widens the pre-grasp (a retry)."""
    rng, hand = sc.rng, sc.hand
    T0 = pose_xy(lay.start, lay.base_z, lay.yaw)
    turn = rng.uniform(-0.5, 0.5) if c.interaction == "grasp" else rng.uniform(-0.15, 0.15)
    T1 = pose_xy(lay.goal, lay.base_z, lay.yaw + turn)
    start = _start_pose(sc, T0[:3, 3], lay.side, lay.base_z + obj["height"])
    start[2, 3] += 2 * extra
    end = start.copy()
    end[:3, 3] += rng.uniform([-0.05, -0.05, -0.03], [0.05, 0.05, 0.03])
    opened = hand.finger_angles({} if c.interaction == "grasp" else _RELAXED)
    base = {}
    if c.interaction == "push":
        push = (lay.goal - lay.start) / max(np.linalg.norm(lay.goal - lay.start), 1e-9)
        T_grasp = _push_pose(sc, model, data, base, T0, push)
        closed = opened
        back = _xy3(-push * (rng.uniform(0.05, 0.08) + extra), rng.uniform(0.03, 0.05) + extra)
        T_pre = T_grasp.copy()
        T_pre[:3, 3] += back
        lift = 0.0
    else:
        T_grasp = _grasp_pose(sc, obj, T0, lay.side)
        if obj["grasp"] == "top":
            T_grasp = _seated(model, data, T_grasp, T0, hand, opened)
        curls = _close_to_contact(model, data, FrameState({hand.body: T_grasp, "object": T0}, {}), hand,
                                  _obj_geoms(model, "object"), _FINGERS)
        closed = hand.finger_angles(curls)
        T_grasp, closed = _holding(model, data, T_grasp, T0, hand, closed)
        T_pre = T_grasp.copy()
        if obj["grasp"] == "side":   # back off from the object along the palm's normal and the fingers
            R = T_grasp[:3, :3]
            T_pre[:3, 3] += R @ [-0.03, 0.0, 0.04 + 0.5 * obj["radius"] + extra] + [0.0, 0.0, 0.02 + extra]
        else:
            T_pre[2, 3] += rng.uniform(0.05, 0.08) + extra
        lift = 0.0 if c.motion == "slide" else float(rng.uniform(0.10, 0.16))
    T_place = T1 @ invert(T0) @ T_grasp
    T_release = _away(T_place, float(rng.uniform(0.03, 0.045)))
    T_after = T_release.copy()
    T_after[2, 3] += float(rng.uniform(0.06, 0.1))
    poses = _SkillPoses(start, T_pre, T_grasp, T_place, T_release, T_after, end)
    states = _moves(sc, n, fps, T0, T1, T_grasp, poses, opened, closed, lift,
                    "push" if c.interaction == "push" else "carry")
    sc.info["object_start"], sc.info["object_goal"] = T0.tolist(), T1.tolist()
    return states


def _pass_over(sc, model, data, n, fps, c: Conditions, lay: Layout, obj: dict) -> list[FrameState]:
    """The hand reaches over the object, passes beyond it, pauses and withdraws; never touches it."""
    rng, hand = sc.rng, sc.hand
    T0 = pose_xy(lay.start, lay.base_z, lay.yaw)
    start = _start_pose(sc, T0[:3, 3], lay.side, lay.base_z + obj["height"])
    opened = hand.finger_angles(_RELAXED)
    phases = [Phase("rest", rng.uniform(0.2, 0.45)), Phase("reach", rng.uniform(0.9, 1.3)),
              Phase("pass", rng.uniform(0.8, 1.3)), Phase("hover", rng.uniform(0.3, 0.6)),
              Phase("withdraw", rng.uniform(0.9, 1.3)), Phase("rest2", rng.uniform(0.2, 0.4))]
    tl = Timeline(phases, n, fps)
    R = rot_z(_heading(-lay.side) + rng.uniform(-0.2, 0.2))
    clearance = float(rng.uniform(0.05, 0.1))
    hand_geoms = _geoms_of(model, f"{hand.body}_")
    obj_geoms = _obj_geoms(model, "object")
    beyond = rng.uniform(0.1, 0.18)
    for _ in range(8):
        z = lay.base_z + obj["height"] + clearance + 0.03 * hand.scale
        over = make_T(R, _xy3(lay.start + 0.1 * lay.side, z))
        past = make_T(R, _xy3(lay.start - beyond * lay.side, z - 0.01))
        states = []
        for k in range(n):
            name, s = tl.at(k)
            m = float(min_jerk(s))
            a, b = {"reach": (start, over), "pass": (over, past), "hover": (past, past),
                    "withdraw": (past, start)}.get(name, (start, start))
            T = interp_pose(a, b, m)
            states.append(FrameState({hand.body: T, "object": T0}, dict(opened), name))
        closest = min(_dist(model, data, st, hand_geoms, obj_geoms) for st in states)
        if closest > 0.01:
            break
        clearance += 0.03
    sc.info["pass_clearance_m"] = round(float(closest), 4)
    _timeline(sc, tl)
    sc.info["object_start"] = sc.info["object_goal"] = T0.tolist()
    return states


def _touches_only_while_interacting(sc: SceneSpec, model, data, states: list[FrameState]) -> bool:
    """No contact while the hand reaches or withdraws (a real hand does not brush the object on the way)."""
    from studio.synth.tasks import CONTACT_DISTANCE

    hand_geoms = [g for g in _geoms_of(model, f"{sc.hand.body}_") if model.geom(g).name != f"{sc.hand.body}_forearm"]
    obj_geoms = _obj_geoms(model, "object")
    return all(_dist(model, data, st, hand_geoms, obj_geoms) > CONTACT_DISTANCE + 0.002
               for st in states if st.phase in ("rest", "reach", "withdraw", "rest2"))


def _dist(model, data, st: FrameState, a, b) -> float:
    apply_state(model, data, st)
    return min_distance(model, data, a, b, distmax=0.2)


def script_wide(sc: SceneSpec, model, data, n_frames: int, fps: float, cond: Conditions, layout: Layout) -> list[FrameState]:
    """Every frame's state of the wide demonstration, then the camera placed to see it."""
    lay = layout
    obj = sc.info["object"]
    if cond.task == "box_open":
        T_box = pose_xy(lay.start, lay.base_z, lay.yaw)
        states = box_script(sc, model, data, n_frames, fps, T_box,
                            lambda T: _start_pose(sc, T[:3, 3] + _xy3(0.1 * lay.side), lay.side,
                                                  lay.base_z + cond.box_size_m[2] + 0.045))
        top = lay.base_z + cond.box_size_m[2]
        half = 0.5 * max(cond.box_size_m[:2])
    elif cond.interaction == "pass":
        states = _pass_over(sc, model, data, n_frames, fps, cond, lay, obj)
        top, half = lay.base_z + obj["height"], 0.5 * obj["extent"]
    else:
        for attempt in range(4):     # contact only while interacting: else start higher, pre-grasp farther
            states = _grasp_or_push(sc, model, data, n_frames, fps, cond, lay, obj, extra=0.04 * attempt)
            if _touches_only_while_interacting(sc, model, data, states):
                break
        sc.info["pose_attempts"] = attempt + 1
        top, half = lay.base_z + obj["height"], 0.5 * obj["extent"]
    idle = sc.info.get("idle_joints", {})
    for st in states:
        st.joints.update(idle)
    sc.info.pop("idle_joints", None)
    sc.info["camera"] = _aim(sc, model, cond, states, lay, top, half)
    return states


def _aim(sc: SceneSpec, model, cond: Conditions, states: list[FrameState], lay: Layout, top: float,
         half: float) -> dict:
    """Place the camera to see the object at its start and goal and the hand while it interacts."""
    pts = []
    for xy in (lay.start, lay.goal):
        for dx in (-half, half):
            for dy in (-half, half):
                for z in (lay.base_z, top):
                    pts.append([xy[0] + dx, xy[1] + dy, z])
    g = sc.hand.grasp_point_H
    busy = [st for st in states if st.phase not in ("rest", "reach", "withdraw", "rest2")]
    for st in busy[::3]:
        T = st.mocap[sc.hand.body]
        pts.append(T[:3, :3] @ g + T[:3, 3])
    target = np.array([*(0.5 * (lay.start + lay.goal)), 0.5 * (lay.base_z + top)])
    return place_camera(sc, model, cond, target, np.array(pts))
