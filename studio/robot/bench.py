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
from studio.robot.ik import fk_world, solve_pose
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
    """Fraction of top-down grasps over the workspace grid the IK reaches (and without collision)."""
    chk = make_checker(model, [], table_height=table_height)
    base = model.T_world_robot[:3, 3]
    total = reached = free = 0
    dists = []
    for z in heights:
        for x in np.linspace(*WORKSPACE_X, nx):
            for y in np.linspace(*WORKSPACE_Y, ny):
                dists.append(float(np.hypot(x - base[0], y - base[1])))
                for yd in yaws_deg:
                    r = solve_pose(model, top_down([x, y, table_height + z], np.deg2rad(yd)), restarts=12)
                    total += 1
                    reached += r.reached
                    free += bool(r.reached and chk.is_valid(r.q))
    return {"poses": total, "reached": reached, "reached_collision_free": free,
            "distance_from_base_m": [round(min(dists), 3), round(max(dists), 3)]}


def bench_planning(robot: str = "panda", repeats: int = 5, verbose: bool = True) -> dict:
    """Measure and print the planning figures (medians over ``repeats`` runs). Returns them as a dict."""
    h = 0.75
    model = load_robot(robot, T_world_robot=default_T_world_robot(h))
    rng = np.random.default_rng(0)
    out: dict = {"robot": model.name}

    # IK per pose: top-down targets over the workspace from the home configuration
    targets = [top_down([rng.uniform(*WORKSPACE_X), rng.uniform(*WORKSPACE_Y), h + rng.uniform(0.02, 0.25)],
                        rng.uniform(-np.pi / 2, np.pi / 2)) for _ in range(100)]
    solve_pose(model, targets[0])  # warm-up (solver construction)
    ts, ok = [], 0
    for T in targets:
        t0 = time.perf_counter()
        r = solve_pose(model, T)
        ts.append(time.perf_counter() - t0)
        ok += r.reached
    out["ik_ms_per_pose_median"] = 1e3 * float(np.median(ts))
    out["ik_reached"] = f"{ok}/{len(targets)}"
    # along a path (seeded by the previous waypoint)
    seg = demo_segments(model, h)[3]
    from studio.robot.ik import solve_path
    tp = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solve_path(model, seg.poses, model.q_home)
        tp.append((time.perf_counter() - t0) / len(seg.poses))
    out["ik_ms_per_path_waypoint_median"] = 1e3 * float(np.median(tp))

    # one collision check (self + table + a box)
    box = {"center": [0.05, 0.0, h + 0.15], "size": [0.04, 0.6, 0.3], "name": "wall"}
    chk = make_checker(model, [box], table_height=h)
    qs = [solve_pose(model, T).q for T in targets[:20]]
    tc = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(50):
            for q in qs:
                chk.is_valid(q)
        tc.append((time.perf_counter() - t0) / (50 * len(qs)))
    out["collision_check_us_median"] = 1e6 * float(np.median(tc))
    out["collision_pairs"] = chk.n_pairs

    # RRTConnect around a wall
    qa = solve_pose(model, top_down([-0.15, 0.0, h + 0.05])).q
    qb = solve_pose(model, top_down([0.25, 0.0, h + 0.05]), qa).q
    tr, oks = [], 0
    for k in range(max(repeats, 5)):
        r = plan_free(model, qa, qb, checker=chk, planner="RRTConnect", timeout_s=2.0, seed=k)
        tr.append(r.planning_ms)
        oks += r.ok
    out["rrtconnect_wall_ms_median"] = float(np.median(tr))
    out["rrtconnect_wall_solved"] = f"{oks}/{len(tr)}"

    # the whole demonstration-like sequence
    obstacle = {"center": [-0.2, 0.15, h + 0.05], "size": [0.1, 0.1, 0.1], "name": "box"}
    tsq, last = [], None
    for _ in range(repeats):
        segs = demo_segments(model, h)
        t0 = time.perf_counter()
        chk2 = make_checker(model, [obstacle], table_height=h)
        last = plan_sequence(model, segs, chk2)
        tsq.append(time.perf_counter() - t0)
    out["sequence_ms_median"] = 1e3 * float(np.median(tsq))
    out["sequence_ok"] = bool(last.ok)
    out["sequence_duration_s"] = round(last.duration, 2)
    out["sequence_stage_ms"] = {k: round(v, 1) for k, v in last.timings_ms.items()}
    out["sequence_problems"] = last.problems[:5]

    out["reachability"] = reachability(model, h)
    if verbose:
        for k, v in out.items():
            print(f"{k:34s} {v:.3f}" if isinstance(v, float) else f"{k:34s} {v}")
    return out


if __name__ == "__main__":
    bench_planning()
