"""Exports of a planned demonstration: the plan as JSON, CSV or a ROS ``JointTrajectory``, the tongs'
state-action arrays, the simulation video and a standalone 3D replay (HTML).

Units everywhere: seconds (plan clock, 0 = plan start), radians for revolute joints and the URDF's units
(metres) for prismatic ones, metres in the world frame (z up, the table top at ``z = table_height``);
``gripper`` is the plan's command, 0 = open .. 1 = closed. ``T_world_robot`` maps robot base coordinates
to world coordinates.

Three layers:

* pure functions on the plan JSON (what ``studio plan --out`` writes, :func:`plan_json`):
  :func:`plan_csv` / :func:`read_plan_csv`, :func:`joint_trajectory` / :func:`joint_trajectory_yaml`,
  :func:`joint_velocities`, :func:`plan_from_json`; on the tongs JSON of an extraction:
  :func:`tongs_arrays`;
* bundle-level exports that need the demonstration: :func:`simulate_json` (MuJoCo, optionally an mp4),
  :func:`scene_html` (a viser scene serialized into viser's own single-file client: it opens from
  ``file://`` without a server and replays the plan on a timeline), :func:`write_export`;
* session-level, cached: :func:`session_plan`, :func:`session_simulation`, :func:`session_export` keep their
  results in ``<session>/cache/export/`` keyed by a hash of exactly their inputs (the extraction's key, the
  robot, the user's grasps, the plan settings, the code versions), so the REST API, the CLI and the UI
  reuse one another's work and an edit that changes nothing costs nothing.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from studio.errors import StudioError

EXPORT_VERSION = 1
CACHE_SUBDIR = "export"
CACHE_KEEP = 6  # newest files kept per kind in a session's export cache


@dataclass(frozen=True)
class ExportFormat:
    """One export format: file name suffix (after ``<stem>-``), HTTP media type, what it holds."""

    name: str
    suffix: str
    media_type: str
    description: str


FORMATS: dict[str, ExportFormat] = {f.name: f for f in (
    ExportFormat("json", "plan.json", "application/json", "the plan, exactly as 'studio plan --out' writes it"),
    ExportFormat("csv", "plan.csv", "text/csv", "joint positions: time (s), one column per joint (rad), gripper "
                 "(0 open .. 1 closed), one row per plan sample"),
    ExportFormat("ros", "joint_trajectory.yaml", "application/x-yaml", "a trajectory_msgs/JointTrajectory as YAML "
                 "(positions rad, velocities rad/s, time_from_start secs/nsecs)"),
    ExportFormat("npz", "tongs.npz", "application/octet-stream", "the tongs' state-action arrays (DeepClaw style; "
                 "demonstrations with the AprilTag tongs only)"),
    ExportFormat("mp4", "simulation.mp4", "video/mp4", "the MuJoCo simulation of the plan"),
    ExportFormat("html", "scene.html", "text/html", "a standalone 3D replay (viser) that opens without a server"),
)}


class ExportError(StudioError):
    """An export cannot be made from this input (the message says why and what to do)."""


class UnknownFormat(ExportError):
    """The export format is not one of :data:`FORMATS`."""


class ExportNotAvailable(ExportError):
    """The export does not apply to this demonstration in its current state (no tongs, no plan samples, ...)."""


def check_format(fmt: str) -> ExportFormat:
    """The :class:`ExportFormat` named ``fmt``; raises :class:`UnknownFormat` listing the formats."""
    f = FORMATS.get(str(fmt).lower().lstrip("."))
    if f is None:
        raise UnknownFormat(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return f


def export_filename(stem: str, fmt: str) -> str:
    """Download file name: ``<stem>-plan.json``, ``<stem>-simulation.mp4``, ..."""
    return f"{stem}-{check_format(fmt).suffix}"


# -- numbers as text ---------------------------------------------------------------------------------
def _num(v: float) -> str:
    """A float as the shortest text that reads back to the same value, always with a decimal point
    (YAML 1.1 reads ``1e-05`` as a string; ``0.00001`` is a float in YAML, CSV and JSON)."""
    return np.format_float_positional(float(v), unique=True, trim="0")


# -- the plan JSON -----------------------------------------------------------------------------------
def plan_json(plan, extraction=None) -> dict[str, Any]:
    """What ``studio plan --out`` writes: ``plan.to_json()`` with the extraction's warnings first."""
    out = plan.to_json()
    if extraction is not None:
        out["warnings"] = list(extraction.warnings) + list(out["warnings"])
    return out


def plan_json_text(out: dict) -> str:
    """The plan JSON as text, byte for byte what ``studio plan --out`` writes."""
    return json.dumps(out)


def _plan_arrays(plan: dict) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(joint names, times (M,) s, positions (M, n), gripper (M,)) of a plan JSON, checked."""
    if not isinstance(plan, dict) or not all(k in plan for k in ("joint_names", "times", "positions", "gripper")):
        raise ExportError("not a plan: a plan JSON has joint_names, times, positions and gripper; write one with "
                          "'studio plan BUNDLE --out plan.json'")
    names = [str(n) for n in plan["joint_names"]]
    try:
        t = np.asarray(plan["times"], float).reshape(-1)
        q = np.asarray(plan["positions"], float).reshape(len(t), -1) if len(t) else np.zeros((0, len(names)))
        g = np.asarray(plan["gripper"], float).reshape(-1)
    except (TypeError, ValueError):
        raise ExportError("the plan's times, positions or gripper are not numbers of matching lengths") from None
    if q.shape[1] != len(names) or len(g) != len(t):
        raise ExportError(f"the plan is inconsistent: {len(t)} times, positions {q.shape}, {len(g)} gripper values "
                          f"for {len(names)} joints")
    if len(t) == 0:
        raise ExportNotAvailable("the plan has no samples (no contact window to plan); add a contact window")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(g))):
        raise ExportError("the plan contains NaN or infinite values")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ExportError("the plan's times must be strictly increasing")
    return names, t, q, g


def plan_from_json(plan: dict):
    """A :class:`studio.plan.Plan` from its JSON (e.g. a cached one) for :func:`studio.simulate.simulate_plan`."""
    from studio.plan import Plan

    names, t, q, g = _plan_arrays(plan)
    T = plan.get("T_world_robot")
    ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
    return Plan(robot=str(plan.get("robot") or "panda"), joint_names=names, times=t, positions=q, gripper=g,
                ee_poses=ee, validity=dict(plan.get("validity") or {}), warnings=list(plan.get("warnings") or []),
                skills=list(plan.get("skills") or []), timing=dict(plan.get("timing") or {}),
                T_world_robot=None if T is None else np.asarray(T, float), grasp=plan.get("grasp"))


# -- CSV -----------------------------------------------------------------------------------------------
def plan_csv(plan: dict) -> str:
    """The plan's joint positions as CSV: header ``time,<joint names>,gripper``, one row per plan sample.

    ``time`` in s from the plan start, joints in rad (URDF units), ``gripper`` 0 open .. 1 closed. Numbers are
    written so that they read back to exactly the plan JSON's values.
    """
    names, t, q, g = _plan_arrays(plan)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time", *names, "gripper"])
    for k in range(len(t)):
        w.writerow([_num(t[k]), *(_num(v) for v in q[k]), _num(g[k])])
    return buf.getvalue()


def read_plan_csv(text: str) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Parse :func:`plan_csv` text: (joint names, times (M,), positions (M, n), gripper (M,))."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or len(rows[0]) < 2 or rows[0][0] != "time" or rows[0][-1] != "gripper":
        raise ExportError("not a plan CSV: the header must be time,<joint names>,gripper")
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], float).reshape(-1, len(rows[0]))
    return rows[0][1:-1], data[:, 0], data[:, 1:-1], data[:, -1]


# -- ROS JointTrajectory -------------------------------------------------------------------------------
def joint_velocities(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(M, n) joint velocities (rad/s) by finite differences on the plan's (possibly uneven) clock: central
    differences inside (``np.gradient`` with the sample times), zero at the first and the last sample (a plan
    starts and ends at rest)."""
    t = np.asarray(times, float)
    q = np.asarray(positions, float)
    if len(t) < 2:
        return np.zeros_like(q)
    v = np.gradient(q, t, axis=0, edge_order=1)
    v[0] = 0.0
    v[-1] = 0.0
    return v


def _duration(t: float) -> dict[str, int]:
    ns = int(round(float(t) * 1e9))
    return {"secs": ns // 1_000_000_000, "nsecs": ns % 1_000_000_000}


def gripper_joint_positions(plan: dict, gripper: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The gripper's finger joints (names, (M, k) positions in URDF units, m) for the plan's gripper command
    (linear between the robot's open and closed positions); no joints for a robot without a gripper spec."""
    from studio.robot.models import load_robot

    g = load_robot(str(plan.get("robot") or "panda")).gripper
    if not g.joints:
        return [], np.zeros((len(gripper), 0))
    o, c = np.asarray(g.open, float), np.asarray(g.closed, float)
    return list(g.joints), o[None, :] + (c - o)[None, :] * np.asarray(gripper, float)[:, None]


def joint_trajectory(plan: dict, frame_id: str = "world", include_gripper: bool = False) -> dict[str, Any]:
    """A ``trajectory_msgs/JointTrajectory`` (ROS 1 field names) as a dict.

    ``header`` (seq 0, stamp 0 = "start now", ``frame_id``), ``joint_names`` (the arm joints; with
    ``include_gripper`` also the finger joints, positions in m), ``points``: per plan sample ``positions``
    (rad), ``velocities`` (rad/s, :func:`joint_velocities`), empty ``accelerations`` and ``effort``,
    ``time_from_start`` ``{secs, nsecs}`` (integers, nanoseconds rounded).
    """
    names, t, q, g = _plan_arrays(plan)
    if include_gripper:
        gn, gq = gripper_joint_positions(plan, g)
        names, q = names + gn, np.concatenate([q, gq], axis=1)
    v = joint_velocities(t, q)
    points = [{"positions": q[k].tolist(), "velocities": v[k].tolist(), "accelerations": [], "effort": [],
               "time_from_start": _duration(t[k])} for k in range(len(t))]
    return {"header": {"seq": 0, "stamp": {"secs": 0, "nsecs": 0}, "frame_id": frame_id},
            "joint_names": names, "points": points}


def _flow(values) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def joint_trajectory_yaml(plan: dict, frame_id: str = "world", include_gripper: bool = False) -> str:
    """:func:`joint_trajectory` as YAML text (block mappings, number lists in flow style, as ``rostopic
    echo`` prints a message); loads with ``yaml.safe_load`` into the same dict."""
    jt = joint_trajectory(plan, frame_id, include_gripper)
    h = jt["header"]
    lines = [f"# trajectory_msgs/JointTrajectory: robot {json.dumps(str(plan.get('robot')))}, "
             f"{len(jt['points'])} points; positions rad (prismatic m), velocities rad/s (m/s)",
             "header:", f"  seq: {h['seq']}", "  stamp:", f"    secs: {h['stamp']['secs']}",
             f"    nsecs: {h['stamp']['nsecs']}", f"  frame_id: {json.dumps(h['frame_id'])}",
             "joint_names: [" + ", ".join(json.dumps(n) for n in jt["joint_names"]) + "]", "points:"]
    for p in jt["points"]:
        d = p["time_from_start"]
        lines += [f"  - positions: {_flow(p['positions'])}", f"    velocities: {_flow(p['velocities'])}",
                  "    accelerations: []", "    effort: []", "    time_from_start:",
                  f"      secs: {d['secs']}", f"      nsecs: {d['nsecs']}"]
    return "\n".join(lines) + "\n"


# -- tongs ---------------------------------------------------------------------------------------------
def tongs_result_from_json(d: dict, smoothing_window: int = 5):
    """A :class:`studio.perception.tongs.TongsResult` from its ``to_json()`` (the extraction's ``tongs``);
    ``object_world`` is not in the JSON and comes back as NaN."""
    from studio.perception.tongs import TongsResult

    def arr(key):
        return np.array([np.nan if x is None else float(x) for x in d.get(key) or []], float)

    T = [None if x is None else np.asarray(x, float) for x in d.get("T_world_tcp") or []]
    n = len(T)
    return TongsResult(fps=float(d.get("fps") or 30.0), T_world_tcp=T, tcp_source=list(d.get("tcp_source") or ["none"] * n),
                       opening_width=arr("opening_width"), width_source=list(d.get("width_source") or ["none"] * n),
                       d1=arr("d1"), d2=arr("d2"), d3=arr("d3"), object_world=np.full((n, 3), np.nan),
                       events=list(d.get("events") or []), contact_windows=[list(w) for w in d.get("contact_windows") or []],
                       grasp_widths=list(d.get("grasp_widths") or []), phases=list(d.get("phases") or []),
                       warnings=list(d.get("warnings") or []), smoothing_window=int(smoothing_window))


def tongs_arrays(tongs: dict | None, fps: float | None = None, smoothing_window: int = 5) -> dict[str, np.ndarray]:
    """The DeepClaw-style state-action arrays (:func:`studio.perception.tongs.state_action_arrays`) of an
    extraction's ``tongs`` JSON. Raises :class:`ExportNotAvailable` when the demonstration has no tongs."""
    from studio.perception.tongs import state_action_arrays

    if not tongs or not tongs.get("T_world_tcp"):
        raise ExportNotAvailable("this demonstration has no tongs (no tongs AprilTags were seen), so there are no "
                                 "state-action arrays; the npz export needs a tongs demonstration")
    res = tongs_result_from_json(tongs, smoothing_window)
    return state_action_arrays(res, fps=fps or res.fps, smoothing_window=smoothing_window)


# -- simulation ----------------------------------------------------------------------------------------
def simulate_json(bundle, extraction, plan: dict, task: str | None = None, video: str | Path | None = None,
                  use_truth: bool = False) -> dict[str, Any]:
    """Simulate the plan JSON in MuJoCo on the demonstration's estimated object (``use_truth``: the synthetic
    ground truth's) and judge it: the verdict of ``studio simulate --json`` (plus ``task_assumed`` when the
    bundle names no task and pick-and-place was assumed). ``video``: also write an mp4 there."""
    from studio.simulate import demo_object, simulate_plan

    p = plan_from_json(plan)
    t = task or bundle.meta.task
    assumed = t is None
    t = t or "pick_place"
    if t not in ("pick_place", "box_open", "tongs"):
        raise ExportError(f"task {t!r} cannot be simulated; use pick_place, box_open or tongs")
    if extraction.table_height is None:
        raise ExportNotAvailable("no table plane was found in the depth, so the scene cannot be built; check depth")
    T0, size, place, extra = demo_object(bundle, extraction, use_truth=use_truth)
    verdict = simulate_plan(p, t, extraction.table_height, T0, size, place, extra, video=video)
    verdict["plan_valid"] = p.valid
    verdict["plan_problems"] = p.validity.get("problems", [])[:10]
    if assumed:
        verdict["task_assumed"] = "the bundle's meta.json names no task: simulated as pick_place"
    return verdict


# -- standalone 3D replay ------------------------------------------------------------------------------
def demo_point_cloud(bundle, frame: int = 0, stride: int = 4, max_points: int = 40_000
                     ) -> tuple[np.ndarray, np.ndarray]:
    """World points (P, 3) m and their RGB colours (P, 3) uint8 from frame ``frame``'s depth, every
    ``stride``-th pixel (``T_world_camera`` maps the camera's optical frame to the world)."""
    d = bundle.depth(frame)
    if d is None:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    rgb = bundle.color(frame)
    K, T = bundle.meta.K, bundle.meta.T_world_camera
    v, u = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
    z = d[v, u].astype(float)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    col = rgb[v, u] if rgb.shape[:2] == d.shape[:2] else np.full((len(pw), 3), 160, np.uint8)
    if len(pw) > max_points:
        keep = np.linspace(0, len(pw) - 1, max_points).astype(int)
        pw, col = pw[keep], col[keep]
    return pw.astype(np.float32), np.asarray(col, np.uint8)


def side_view(base: np.ndarray, centre: np.ndarray, towards: np.ndarray | None = None,
              distance: float = 1.3, height: float = 0.8) -> np.ndarray:
    """A camera position (world, m) looking at ``centre`` from the side of the robot base -> ``centre`` line
    (so the arm does not hide the work), ``distance`` m away and ``height`` m up; on the side of ``towards``
    (e.g. the demonstration camera) when given."""
    d = np.asarray(centre, float) - np.asarray(base, float)
    d[2] = 0.0
    n = np.linalg.norm(d)
    d = d / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    side = np.array([-d[1], d[0], 0.0])
    if towards is not None and np.dot(np.asarray(towards, float) - centre, side) < 0:
        side = -side
    return np.asarray(centre, float) + distance * side - 0.3 * distance * d + np.array([0.0, 0.0, height])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scene_html(plan: dict, table_height: float | None = None, demo_path: np.ndarray | None = None,
               points: np.ndarray | None = None, colors: np.ndarray | None = None,
               camera_position: np.ndarray | None = None, look_at: np.ndarray | None = None,
               rate_hz: float = 20.0, title: str | None = None,
               on_step: Callable[[], None] | None = None) -> str:
    """A standalone HTML replay of the plan: viser's single-file web client (from the installed viser
    package) with the serialized scene embedded (base64), which viser's client plays back on a timeline
    with play/pause and speed. Opens from ``file://`` without any server or network.

    The scene (world frame, z up, m): the table top (``table_height``; default the robot base height), the
    demonstration's points over the table (``points`` (P, 3) with ``colors`` (P, 3) uint8), the demonstrated hand/TCP path
    (``demo_path`` (N, 3), orange), the planned end-effector path (green), the frames with plan problems (red), a
    label with the plan's validity, and the robot (its URDF meshes)
    moving through the plan, sampled at ``rate_hz`` on the plan's clock (joints interpolated linearly, the
    gripper from its 0..1 command). ``camera_position`` / ``look_at``: the initial view (default: :func:`side_view` of the middle of the robot
    base, the planned path and the demonstration path).
    A viser server runs on a free local port only while the scene is recorded. ``on_step()`` is called per
    recorded sample (progress).
    """
    import viser
    import viser.transforms as vtf
    from viser.extras import ViserUrdf

    from studio.robot.models import load_robot

    names, t, q, g = _plan_arrays(plan)
    T_wr = np.asarray(plan["T_world_robot"], float) if plan.get("T_world_robot") is not None else np.eye(4)
    table = float(T_wr[2, 3] if table_height is None else table_height)
    model = load_robot(str(plan.get("robot") or "panda"), T_world_robot=T_wr)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=_free_port(), label="studio export", verbose=False)
    try:
        sc = server.scene
        sc.set_up_direction("+z")
        ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
        ee_pts = ee[:, :3, 3] if len(ee) else np.zeros((0, 3))
        demo_full = np.zeros((0, 3)) if demo_path is None else np.asarray(demo_path, float).reshape(-1, 3)
        demo = demo_full[np.all(np.isfinite(demo_full), axis=1)]
        xy = np.concatenate([T_wr[None, :2, 3], ee_pts[:, :2], demo[:, :2]])
        lo, hi = xy.min(0) - 0.25, xy.max(0) + 0.25
        sc.add_box("/table", color=(196, 170, 130), dimensions=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 0.02),
                   position=(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), table - 0.0101))
        if points is not None and len(points):   # the work space only: over the table, not walls or floor
            pts = np.asarray(points, np.float32).reshape(-1, 3)
            cols = np.asarray(colors if colors is not None else np.full((len(pts), 3), 160), np.uint8).reshape(-1, 3)
            keep = (np.all(pts[:, :2] >= lo, axis=1) & np.all(pts[:, :2] <= hi, axis=1)
                    & (pts[:, 2] > table - 0.03) & (pts[:, 2] < table + 0.8))
            if keep.any():
                sc.add_point_cloud("/demo/points", pts[keep], cols[keep], point_size=0.004)
        if len(demo) >= 2:
            sc.add_line_segments("/demo/path", np.stack([demo[:-1], demo[1:]], 1), colors=(240, 140, 20),
                                 thickness=3.0, thickness_units="screen")
        if len(ee_pts) >= 2:
            sc.add_line_segments("/plan/path", np.stack([ee_pts[:-1], ee_pts[1:]], 1), colors=(40, 180, 60),
                                 thickness=3.0, thickness_units="screen")
        v = plan.get("validity") or {}
        for i, prob in enumerate(v.get("problems") or []):   # problems at demonstration frames: red, as in the studio
            f = prob.get("frame")
            if isinstance(f, int) and 0 <= f < len(demo_full) and np.all(np.isfinite(demo_full[f])):
                pos = demo_full[f] + np.array([0.0, 0.0, 0.004 * i])
                sc.add_icosphere(f"/plan/problem_{i}", radius=0.012, color=(220, 40, 40), position=tuple(pos))
        label = title or (f"{plan.get('robot')} plan: {'valid' if v.get('valid') else 'NOT valid'}, "
                          f"{t[-1]:.1f} s" + (f", {len(v.get('problems') or [])} problem(s)" if v.get("problems") else ""))
        sc.add_label("/plan/label", label, position=(float(T_wr[0, 3]), float(T_wr[1, 3]), table + 1.0))
        sc.add_frame("/robot", show_axes=False, wxyz=vtf.SO3.from_matrix(T_wr[:3, :3]).wxyz, position=T_wr[:3, 3])
        urdf = ViserUrdf(server, model.urdf_path, root_node_name="/robot")
        centre = np.concatenate([ee_pts, demo, T_wr[None, :3, 3]]).mean(0) if len(ee_pts) or len(demo) else T_wr[:3, 3]
        if look_at is not None:
            centre = np.asarray(look_at, float)
        if camera_position is None:
            camera_position = side_view(T_wr[:3, 3], centre)
        server.initial_camera.position = tuple(float(x) for x in camera_position)
        server.initial_camera.look_at = tuple(float(x) for x in centre)
        joint_names = urdf.get_actuated_joint_names()
        gs = model.gripper

        def cfg_at(tk: float) -> np.ndarray:
            values = {n: float(np.interp(tk, t, q[:, i])) for i, n in enumerate(names)}
            gk = float(np.interp(tk, t, g))
            for j, o, c in zip(gs.joints, gs.open, gs.closed):
                values[j] = o + (c - o) * gk
            for j, val in model.fixed_joints.items():
                values.setdefault(j, val)
            return np.array([values.get(n, 0.0) for n in joint_names], float)

        urdf.update_cfg(cfg_at(0.0))
        serializer = server.get_scene_serializer()
        dt = 1.0 / float(rate_hz)
        n_steps = int(np.floor(float(t[-1]) * rate_hz + 1e-9)) + 1
        for k in range(n_steps):
            if k:
                urdf.update_cfg(cfg_at(min(k * dt, float(t[-1]))))
            serializer.insert_sleep(dt)
            if on_step is not None:
                on_step()
        return serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def scene_html_for_demo(bundle, extraction, plan: dict, rate_hz: float = 20.0,
                        on_step: Callable[[], None] | None = None) -> str:
    """:func:`scene_html` with the demonstration's first frame as points, its trajectory and table height,
    seen from the side of the robot that the demonstration camera was on."""
    pts, cols = demo_point_cloud(bundle, 0)
    traj = np.asarray(extraction.trajectory_world, float) if extraction is not None else None
    T_wr = np.asarray(plan.get("T_world_robot") or np.eye(4), float)
    ok = traj is not None and bool(np.all(np.isfinite(traj), axis=1).any())
    ref = traj[np.all(np.isfinite(traj), axis=1)].mean(0) if ok else T_wr[:3, 3]
    centre = 0.5 * (ref + T_wr[:3, 3]) + np.array([0.0, 0.0, 0.15])
    position = side_view(T_wr[:3, 3], centre, towards=np.asarray(bundle.meta.T_world_camera, float)[:3, 3])
    th = None if extraction is None else extraction.table_height
    return scene_html(plan, th, traj, pts, cols, camera_position=position, look_at=centre, rate_hz=rate_hz,
                      on_step=on_step)


# -- writing files -------------------------------------------------------------------------------------
def _write_atomic(path: Path, data: bytes | str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def _video_to(path: Path, make: Callable[[Path], Any]) -> Any:
    """Run ``make(tmp_path)`` writing an mp4 beside ``path``, then move it into place (atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".mp4", dir=path.parent)
    os.close(fd)
    try:
        out = make(Path(tmp))
        if not Path(tmp).is_file() or Path(tmp).stat().st_size == 0:
            raise ExportError("the simulation wrote no video frames")
        os.replace(tmp, path)
        return out
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_export(fmt: str, out: str | Path, plan: dict | None = None, bundle=None, extraction=None,
                 task: str | None = None, include_gripper: bool = False, smoothing_window: int = 5,
                 on_step: Callable[[], None] | None = None) -> dict[str, Any]:
    """Write export ``fmt`` to ``out`` (atomically) from the plan JSON and, where needed, the bundle and its
    extraction; returns facts about what was written (``path``, ``bytes``, and per format e.g. ``rows``,
    ``verdict``). ``npz`` needs only the extraction; ``mp4`` and ``html`` need the bundle too."""
    f = check_format(fmt)
    out = Path(out)
    info: dict[str, Any] = {"format": f.name}
    if f.name == "npz":
        if extraction is None:
            raise ExportError("the npz export needs the extraction (tongs state)")
        arrays = tongs_arrays(extraction.tongs if not isinstance(extraction, dict) else extraction.get("tongs"),
                              fps=None, smoothing_window=smoothing_window)
        from studio.perception.tongs import save_npz

        save_npz(out, arrays)
        info["frames"] = int(len(arrays["times"]))
    else:
        if plan is None:
            raise ExportError(f"the {f.name} export needs a plan")
        if f.name != "json":
            require_motion(plan)
        if f.name == "json":
            _plan_arrays(plan)
            _write_atomic(out, plan_json_text(plan))
        elif f.name == "csv":
            text = plan_csv(plan)
            _write_atomic(out, text)
            info["rows"] = text.count("\n") - 1
        elif f.name == "ros":
            _write_atomic(out, joint_trajectory_yaml(plan, include_gripper=include_gripper))
        elif f.name == "mp4":
            if bundle is None or extraction is None:
                raise ExportError("the mp4 export needs the bundle and its extraction (the simulated scene)")
            info["verdict"] = _video_to(out, lambda p: simulate_json(bundle, extraction, plan, task, video=p))
        elif f.name == "html":
            if bundle is None:
                html = scene_html(plan, on_step=on_step)
            else:
                html = scene_html_for_demo(bundle, extraction, plan, on_step=on_step)
            _write_atomic(out, html)
    info["path"] = str(out)
    info["bytes"] = out.stat().st_size
    return info


# -- sessions: cached plan, simulation and exports -----------------------------------------------------
_session_locks: dict[tuple[str, str], threading.Lock] = {}
_session_locks_guard = threading.Lock()


def _session_lock(store, session_id: str) -> threading.Lock:
    with _session_locks_guard:
        return _session_locks.setdefault((str(store.root), session_id), threading.Lock())


def _hash(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:24]


def user_grasps(ann: dict) -> dict[str, list] | None:
    """The user's grasps in the annotations, in :func:`studio.plan.plan_extraction`'s form ``{"<window
    index>": 4x4 T_world_grasp}`` (world, m): ``annotations["grasp"]["windows"]`` (earlier forms migrated by
    :class:`studio.annotations.Annotations`). None when there is none; a malformed pose raises
    :class:`ExportError`."""
    from studio.annotations import Annotations

    out = {}
    for k, v in Annotations.load(ann).user_grasps.items():
        try:
            T = np.asarray(v, float)
        except (TypeError, ValueError):
            T = np.zeros(0)
        R = T[:3, :3] if T.shape == (4, 4) else None
        if R is None or not np.all(np.isfinite(T)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-3) \
                or np.linalg.det(R) < 0:
            raise ExportError(f"the grasp of contact window {int(k) + 1} is not a rigid 4x4 pose (world, m); reset "
                              "it in the Grasp panel or PATCH annotations with a valid pose")
        out[str(int(k))] = T.tolist()
    return out or None


def plan_settings_from_annotations(ann: dict):
    """The :class:`studio.plan.PlanSettings` of a session's annotations (:class:`studio.annotations.Annotations`):
    ``robot``, the robot base ``base_xy_yaw`` ([x, y] m on the table top, yaw deg) and the ``speed``
    scaling; the defaults otherwise (those of ``studio plan``). Bad values raise :class:`ExportError` naming
    the fix."""
    from pydantic import ValidationError

    from studio.annotations import Annotations
    from studio.plan import PlanSettings

    a = Annotations.load(ann)
    kw: dict[str, Any] = {"robot": a.robot or "panda"}
    if a.base_xy_yaw is not None:
        kw["base_xy_yaw"] = a.base_xy_yaw
    if a.speed is not None:
        kw["speed"] = a.speed
    try:
        return PlanSettings(**kw)
    except ValidationError as e:
        what = "; ".join(f"{'.'.join(str(x) for x in er['loc'])}: {er['msg']}" for er in e.errors())
        raise ExportError(f"the robot base or speed in the annotations is invalid ({what}); the base is [x, y] m "
                          "and yaw deg, the speed in (0, 1]: fix them in the Plan panel") from None


@dataclass
class SessionInputs:
    """What a session's plan depends on, and the key of it."""

    annotations: dict
    extraction_key: str
    plan_settings: Any  # studio.plan.PlanSettings
    user_grasps: dict | None
    plan_key: str


def session_inputs(store, session_id: str, plan_settings=None) -> SessionInputs:
    """The session's current plan inputs and their key (opens the bundle lazily: no frames decoded)."""
    from studio.plan import PLAN_VERSION
    from studio.session import with_camera

    ann = store.annotations(session_id)
    st = plan_settings or plan_settings_from_annotations(ann)
    bundle = with_camera(store.open_bundle(session_id), ann.get("camera"))
    try:
        ekey = store.extraction_key(bundle, store.settings(session_id, ann), ann)
    finally:
        bundle.close()
    grasps = user_grasps(ann)
    key = _hash("plan", EXPORT_VERSION, PLAN_VERSION, ekey, st.model_dump(), grasps)
    return SessionInputs(ann, ekey, st, grasps, key)


def _cache_dir(store, session_id: str) -> Path:
    d = store.cache_dir(session_id) / CACHE_SUBDIR
    d.mkdir(parents=True, exist_ok=True)
    return d


def _prune(folder: Path, prefix: str, keep: int = CACHE_KEEP) -> None:
    files = sorted((p for p in folder.glob(f"{prefix}-*") if p.is_file()), key=lambda p: p.stat().st_mtime,
                   reverse=True)
    for p in files[keep:]:
        with contextlib.suppress(OSError):
            p.unlink()


@dataclass
class CachedResult:
    """A session result: its JSON, the inputs' key, whether it came from the cache, and compute seconds."""

    json: dict
    key: str
    cached: bool
    seconds: float
    path: Path | None = None


class _Work:
    """The session's bundle and extraction, opened / computed on first use and closed at the end."""

    def __init__(self, store, session_id: str, inputs: SessionInputs):
        self.store, self.sid, self.inputs = store, session_id, inputs
        self._bundle = None
        self._extraction = None

    @property
    def bundle(self):
        from studio.session import with_camera

        if self._bundle is None:
            self._base = self.store.open_bundle(self.sid)
            self._bundle = with_camera(self._base, self.inputs.annotations.get("camera"))
        return self._bundle

    @property
    def extraction(self):
        if self._extraction is None:
            _ = self.bundle
            self._extraction = self.store.extract(self.sid, bundle=self._base, ann=self.inputs.annotations,
                                                  preload=False).extraction
        return self._extraction

    def close(self) -> None:
        if self._bundle is not None:
            self._base.close()


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def _state_errors():
    """A plain :class:`StudioError` from planning or simulating a session (no table plane, the object never
    seen alone, ...) is about the session's state: re-raised as :class:`ExportNotAvailable` (HTTP 409)."""
    try:
        yield
    except StudioError as e:
        if type(e) is StudioError:
            raise ExportNotAvailable(str(e)) from None
        raise


def require_motion(plan: dict) -> None:
    """Raise :class:`ExportNotAvailable` when the plan follows no contact window (it only holds the robot at
    home: no window, or no 3D grasp point in any): nothing to export as motion or to simulate."""
    _plan_arrays(plan)
    if len(plan["times"]) < 2 or not plan.get("skills"):
        raise ExportNotAvailable("the plan follows no contact window (none was found or set, or it has no 3D grasp "
                                 "point), so there is no motion to export or simulate; add a contact window on the "
                                 "timeline or fix the hand box, then plan again")


def _plan_locked(work: _Work, folder: Path) -> CachedResult:
    from studio.plan import plan_extraction

    key = work.inputs.plan_key
    path = folder / f"plan-{key}.json"
    saved = _read_json(path)
    if saved is not None:
        return CachedResult(saved, key, True, 0.0, path)
    t0 = time.perf_counter()
    with _state_errors():
        plan = plan_extraction(work.bundle, work.extraction, work.inputs.plan_settings, work.inputs.user_grasps)
    out = plan_json(plan, work.extraction)
    _write_atomic(path, plan_json_text(out))
    _prune(folder, "plan")
    return CachedResult(out, key, False, time.perf_counter() - t0, path)


def session_plan(store, session_id: str, plan_settings=None) -> CachedResult:
    """The plan of the session's current extraction and annotations (robot, robot base, speed and the
    user's grasps: :func:`plan_settings_from_annotations`, :func:`user_grasps`): from ``cache/export/plan-<key>.json``
    when its inputs' key matches, else computed now (the extraction's stages come from the pipeline cache)."""
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            return _plan_locked(work, _cache_dir(store, session_id))
    finally:
        work.close()


def _sim_key(plan_key: str, task: str | None) -> str:
    return _hash("simulate", EXPORT_VERSION, plan_key, task)


def session_simulation(store, session_id: str, video: bool = False, plan_settings=None) -> CachedResult:
    """The MuJoCo verdict of the session's plan (:func:`simulate_json`, on the estimated object), cached as
    ``cache/export/simulate-<key>.json``; with ``video`` also ``simulate-<key>.mp4`` (``result.path``)."""
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            folder = _cache_dir(store, session_id)
            plan = _plan_locked(work, folder)
            key = _sim_key(plan.key, None)
            jpath, vpath = folder / f"simulate-{key}.json", folder / f"simulate-{key}.mp4"
            saved = _read_json(jpath)
            if saved is not None and (not video or vpath.is_file()):
                return CachedResult(saved, key, True, 0.0, vpath if video else None)
            require_motion(plan.json)   # an empty plan is a clear 409, not a simulator error
            t0 = time.perf_counter()
            with _state_errors():
                if video:
                    verdict = _video_to(vpath, lambda p: simulate_json(work.bundle, work.extraction, plan.json,
                                                                       video=p))
                    verdict["video"] = vpath.name
                else:
                    verdict = simulate_json(work.bundle, work.extraction, plan.json)
            from studio.session import json_safe

            verdict = json_safe(verdict)
            _write_atomic(jpath, json.dumps(verdict))
            _prune(folder, "simulate", 2 * CACHE_KEEP)
            return CachedResult(verdict, key, False, time.perf_counter() - t0, vpath if video else None)
    finally:
        work.close()


@dataclass
class ExportFile:
    """A written export: the file, the download name, its media type, and whether it came from the cache."""

    path: Path
    filename: str
    media_type: str
    cached: bool


def session_export(store, session_id: str, fmt: str, plan_settings=None, include_gripper: bool = False) -> ExportFile:
    """Export ``fmt`` (:data:`FORMATS`) of the session's current state into ``cache/export/`` (reused while
    its inputs do not change) and return where it is; the download name is ``<session>-<suffix>``.
    ``include_gripper``: the ``ros`` export lists the finger joints too."""
    f = check_format(fmt)
    name = export_filename(session_id, f.name)
    if f.name == "mp4":
        r = session_simulation(store, session_id, video=True, plan_settings=plan_settings)
        return ExportFile(r.path, name, f.media_type, r.cached)
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            folder = _cache_dir(store, session_id)
            if f.name == "npz":
                settings = store.settings(session_id, inputs.annotations)
                key = _hash("npz", EXPORT_VERSION, inputs.extraction_key, settings.perception.tongs.smoothing_window)
                path = folder / f"npz-{key}.npz"
                if path.is_file():
                    return ExportFile(path, name, f.media_type, True)
                run = store.extraction(session_id)   # JSON is enough (cached after the first extraction)
                write_export("npz", path, extraction=run.json,
                             smoothing_window=settings.perception.tongs.smoothing_window)
                _prune(folder, "npz")
                return ExportFile(path, name, f.media_type, False)
            plan = _plan_locked(work, folder)
            if f.name == "json":   # the plan as it is, valid or not (its validity report says why)
                return ExportFile(plan.path, name, f.media_type, plan.cached)
            require_motion(plan.json)
            grip = include_gripper and f.name == "ros"
            path = folder / f"{f.name}-{_hash(f.name, EXPORT_VERSION, plan.key, grip)}.{f.suffix.rsplit('.', 1)[-1]}"
            if path.is_file():
                return ExportFile(path, name, f.media_type, True)
            write_export(f.name, path, plan.json, bundle=work.bundle if f.name == "html" else None,
                         extraction=work.extraction if f.name == "html" else None, include_gripper=grip)
            _prune(folder, f.name)
            return ExportFile(path, name, f.media_type, False)
    finally:
        work.close()
