"""Benchmarks of the robot side of planning (medians of repeated runs; the machine may be shared).

:func:`bench_planning` measures IK per pose, one collision check, RRTConnect around a wall, and the whole
planning of a 10 s demonstration-like pick-and-place (home -> pre-grasp free-space, 10 cm slow approach,
200 follow waypoints from IK, withdraw, home), plus reachability of top-down grasps over the
demonstration workspace from the default robot placement.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from studio.robot.collision import make_checker
from studio.robot.ik import FLIP_Z, fk_world, solve_path, solve_pose
from studio.robot.models import RobotModel, default_T_world_robot, load_robot
from studio.robot.planning import plan_free
from studio.robot.sequence import plan_sequence
from studio.transforms import make_T, rot_z

#: the demonstrations' workspace on the table (world, m)
WORKSPACE_X = (-0.25, 0.35)
WORKSPACE_Y = (-0.2, 0.2)
TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # gripper z (approach) along world -z


@dataclass
class DemoSegment:
    """A minimal segment (the fields :func:`studio.robot.sequence.plan_sequence` reads)."""

    kind: str
    poses: np.ndarray
    gripper: np.ndarray
    speed: float = 1.0
    times: np.ndarray | None = None
    frames: list[int] = field(default_factory=list)
    q_goal: np.ndarray | None = None


def top_down(p: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """``T_world_ee`` (4x4) of a top-down grasp at ``p`` (3,) world m, turned by ``yaw`` rad about z."""
    return make_T(rot_z(yaw) @ TOP_DOWN, np.asarray(p, float))


def demo_segments(model: RobotModel, table_height: float, n_follow: int = 200, duration_s: float = 10.0,
                  yaw0: float = 0.0) -> list[DemoSegment]:
    """A pick-and-place like a demonstration: grasp at (0.0, 0.05), lift 15 cm, carry on an arc to
    (0.2, -0.1) turning the gripper by 0.3 rad, put down; pre-grasp and withdraw 10 cm above; home at
    both ends. ``yaw0`` (rad): the grasp's yaw about world z. World, m."""
    h = table_height
    grasp = np.array([0.0, 0.05, h + 0.03])
    place = np.array([0.2, -0.1, h + 0.03])
    s = np.linspace(0.0, 1.0, n_follow)
    smooth = 10 * s**3 - 15 * s**4 + 6 * s**5
    pts = grasp[None] + (place - grasp)[None] * smooth[:, None]
    pts[:, 2] += 0.15 * np.sin(np.pi * smooth)
    pts[:, 1] += 0.05 * np.sin(np.pi * smooth)
    yaw = yaw0 + 0.3 * smooth
    follow = np.stack([top_down(p, a) for p, a in zip(pts, yaw)])
    approach = np.stack([top_down(grasp + [0, 0, 0.10 * (1 - k / 9)], yaw0) for k in range(10)])
    withdraw = np.stack([top_down(place + [0, 0, 0.10 * k / 9], yaw[-1]) for k in range(10)])
    home = fk_world(model, model.q_home)
    frames = list(range(30, 30 + n_follow))
    return [
        DemoSegment("free", approach[:1], np.zeros(1)),
        DemoSegment("approach", approach, np.zeros(10), speed=0.25),
        DemoSegment("dwell", approach[-1:], np.array([0.0, 1.0]), times=np.array([0.0, 0.4])),
        DemoSegment("follow", follow, np.ones(n_follow), times=np.linspace(0, duration_s, n_follow), frames=frames),
        DemoSegment("dwell", follow[-1:], np.array([1.0, 0.0]), times=np.array([0.0, 0.4])),
        DemoSegment("retreat", withdraw, np.zeros(10), speed=0.25),
        DemoSegment("free", home[None], np.zeros(1), q_goal=model.q_home),
    ]


def reachability(model: RobotModel, table_height: float, heights: tuple[float, ...] = (0.02, 0.10, 0.25),
                 yaws_deg: tuple[float, ...] = (0, 45, 90, 135), nx: int = 7, ny: int = 5) -> dict:
    """Top-down grasps over the workspace grid: how many the IK reaches, reaches without collision
    (self + table), and with joints more than 0.05 rad inside their limits; exact yaw, and with the
    symmetric grasp (turned by pi) allowed."""
    chk = make_checker(model, [], table_height=table_height)
    base = model.T_world_robot[:3, 3]
    out = {"poses": 0, "reached": 0, "collision_free": 0, "clear_of_limits": 0,
           "symmetric_collision_free": 0, "symmetric_clear_of_limits": 0}
    dists = []
    for z in heights:
        for x in np.linspace(*WORKSPACE_X, nx):
            for y in np.linspace(*WORKSPACE_Y, ny):
                dists.append(float(np.hypot(x - base[0], y - base[1])))
                for yd in yaws_deg:
                    T = top_down([x, y, table_height + z], np.deg2rad(yd))
                    r = solve_pose(model, T, restarts=12)
                    out["poses"] += 1
                    out["reached"] += r.reached
                    free = bool(r.reached and chk.is_valid(r.q))
                    out["collision_free"] += free
                    out["clear_of_limits"] += free and r.limit_margin_rad >= 0.05
                    rf = solve_pose(model, T @ FLIP_Z, restarts=12)
                    free_f = bool(rf.reached and chk.is_valid(rf.q))
                    out["symmetric_collision_free"] += free or free_f
                    out["symmetric_clear_of_limits"] += (free and r.limit_margin_rad >= 0.05) or \
                        (free_f and rf.limit_margin_rad >= 0.05)
    out["distance_from_base_m"] = [round(min(dists), 3), round(max(dists), 3)]
    return out


def _timed(fn, *args, **kw) -> tuple[object, float, float]:
    """``(result, wall s, CPU s)`` of one call (CPU time of the process: on a shared machine wall time is
    inflated by other processes, CPU time much less)."""
    w, c = time.perf_counter(), time.process_time()
    r = fn(*args, **kw)
    return r, time.perf_counter() - w, time.process_time() - c


def bench_planning(robot: str = "panda", repeats: int = 5, verbose: bool = True, reach: bool = True) -> dict:
    """Measure and print the planning figures (medians over ``repeats`` runs; wall and CPU time).

    Returns them as a dict: ``ik_ms`` (one pose from home), ``ik_path_ms_per_waypoint``,
    ``collision_check_us``, ``rrtconnect_wall_ms`` (around a 4 cm wall), ``sequence_ms`` (a 10 s
    demonstration-like pick and place, target <= 250 ms), ``reachability`` (``reach``)."""
    h = 0.75
    model = load_robot(robot, T_world_robot=default_T_world_robot(h))
    rng = np.random.default_rng(0)
    out: dict = {"robot": model.name}

    def med(xs: list[float], unit: float) -> float:
        return round(unit * float(np.median(xs)), 3)

    # IK per pose: top-down targets over the workspace from the home configuration
    targets = [top_down([rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y), h + rng.uniform(0.02, 0.25)],
                        rng.uniform(-np.pi / 2, np.pi / 2)) for _ in range(100)]
    solve_pose(model, targets[0])  # warm-up (solver construction)
    tw, tc, ok = [], [], 0
    for T in targets:
        r, w, c = _timed(solve_pose, model, T)
        tw.append(w)
        tc.append(c)
        ok += r.reached
    out["ik_ms"] = {"wall": med(tw, 1e3), "cpu": med(tc, 1e3), "reached": f"{ok}/{len(targets)}"}
    # along a path (seeded by the previous waypoint)
    seg = demo_segments(model, h)[3]
    tw, tc = [], []
    for _ in range(repeats):
        _, w, c = _timed(solve_path, model, seg.poses, model.q_home)
        tw.append(w / len(seg.poses))
        tc.append(c / len(seg.poses))
    out["ik_path_ms_per_waypoint"] = {"wall": med(tw, 1e3), "cpu": med(tc, 1e3)}

    # one collision check (self + table + a wall)
    box = {"center": [0.05, 0.0, h + 0.15], "size": [0.04, 0.6, 0.3], "name": "wall"}
    chk = make_checker(model, [box], table_height=h)
    qs = [solve_pose(model, T).q for T in targets[:20]]

    def checks() -> None:
        for _ in range(50):
            for q in qs:
                chk.is_valid(q)

    tw, tc = [], []
    for _ in range(repeats):
        _, w, c = _timed(checks)
        tw.append(w / (50 * len(qs)))
        tc.append(c / (50 * len(qs)))
    out["collision_check_us"] = {"wall": med(tw, 1e6), "cpu": med(tc, 1e6), "pairs": chk.n_pairs}

    # RRTConnect around the wall
    qa = solve_pose(model, top_down([-0.15, 0.0, h + 0.05])).q
    qb = solve_pose(model, top_down([0.25, 0.0, h + 0.05]), qa).q
    tw, tc, oks = [], [], 0
    for k in range(max(repeats, 5)):
        r, w, c = _timed(plan_free, model, qa, qb, checker=chk, planner="RRTConnect", timeout_s=2.0, seed=k)
        tw.append(w)
        tc.append(c)
        oks += r.ok
    out["rrtconnect_wall_ms"] = {"wall": med(tw, 1e3), "cpu": med(tc, 1e3), "solved": f"{oks}/{len(tw)}"}

    # the whole demonstration-like sequence (checker construction included)
    obstacle = {"center": [-0.2, 0.15, h + 0.05], "size": [0.1, 0.1, 0.1], "name": "box"}

    def sequence() -> object:
        return plan_sequence(model, demo_segments(model, h), make_checker(model, [obstacle], table_height=h))

    tw, tc, last = [], [], None
    for _ in range(repeats):
        last, w, c = _timed(sequence)
        tw.append(w)
        tc.append(c)
    out["sequence_ms"] = {"wall": med(tw, 1e3), "cpu": med(tc, 1e3), "ok": bool(last.ok),
                          "duration_s": round(last.duration, 2),
                          "stages_ms": {k: round(v, 1) for k, v in last.timings_ms.items()},
                          "problems": last.problems[:3]}
    if reach:
        out["reachability"] = reachability(model, h)
    if verbose:
        for k, v in out.items():
            print(f"{k:26s} {v}")
    return out


if __name__ == "__main__":
    bench_planning()
