"""Free-space motion planning of the arm in joint space (OMPL), then shortcutting and smoothing.

Configurations ``q`` are (n_arm,) rad in the order of ``model.arm_joints``. Obstacles are given in the
world (see :mod:`studio.robot.collision`). A motion between two configurations is checked at states no
more than ``resolution * extent`` apart (L2 in joint space, rad; ``extent`` is the diagonal of the joint
box, as OMPL measures it): STACK.md found the default 0.01 lets a finger pass through a 4 cm wall, 0.001
is safe. OMPL's own ``simplifySolution`` costs more than planning, so shortcutting is done here.

OMPL objects live only inside :func:`plan_free` (module-level ones leak at exit with nanobind).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from studio.robot.collision import Box, CollisionChecker, make_checker
from studio.robot.models import RobotError, RobotModel

PLANNERS = ("RRTConnect", "RRTstar", "PRM", "BITstar")
DEFAULT_RESOLUTION = 0.001


@dataclass
class PlanResult:
    """A joint-space path ``path`` (M, n_arm) rad from start to goal (both included) when ``ok``.

    ``message`` says what happened (or what to do); ``planning_ms`` is the wall time of the whole call,
    ``planner`` the planner used (``"direct"`` when the straight line was free).
    """

    path: np.ndarray
    ok: bool
    message: str
    planning_ms: float = 0.0
    planner: str = ""


def motion_step(model: RobotModel, resolution: float = DEFAULT_RESOLUTION) -> float:
    """Largest joint-space step (rad, L2) between checked states: ``resolution`` times the joint box diagonal."""
    return float(resolution * np.linalg.norm(model.q_max - model.q_min))


def motion_valid(checker: CollisionChecker, qa: np.ndarray, qb: np.ndarray, step: float) -> bool:
    """True if the straight joint-space segment ``qa`` -> ``qb`` (rad) is free at states ``step`` rad apart.

    States are checked coarse-to-fine (bisection order), so a blocked segment is usually rejected early.
    """
    d = float(np.linalg.norm(qb - qa))
    n = max(1, int(np.ceil(d / step)))
    if not checker.is_valid(qb):
        return False
    # bisection order over the interior states 1..n-1
    order: list[int] = []
    stack = [(0, n)]
    while stack:
        lo, hi = stack.pop(0)
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        order.append(mid)
        stack += [(lo, mid), (mid, hi)]
    for k in order:
        if not checker.is_valid(qa + (qb - qa) * (k / n)):
            return False
    return True


def path_valid(checker: CollisionChecker, path: np.ndarray, step: float) -> bool:
    """True if every segment of ``path`` (M, n) rad is free (see :func:`motion_valid`)."""
    if len(path) and not checker.is_valid(path[0]):
        return False
    return all(motion_valid(checker, path[i], path[i + 1], step) for i in range(len(path) - 1))


def shortcut(checker: CollisionChecker, path: np.ndarray, step: float, rng: np.random.Generator,
             budget_s: float = 0.03, max_tries: int | None = None) -> np.ndarray:
    """A shorter collision-free path with the same ends: greedy then random shortcuts (pure joint space).

    Greedy: from each kept vertex, jump to the farthest later vertex reachable in a straight line. Random:
    pick two points on the path (anywhere on its segments) and connect them if the segment is free.
    Stops after ``max_tries`` random attempts (default 4 per vertex left after the greedy pass) or
    ``budget_s`` seconds.
    """
    P = [np.asarray(p, float) for p in path]
    if len(P) <= 2:
        return np.array(P)
    # greedy pass
    out, i = [P[0]], 0
    while i < len(P) - 1:
        j = len(P) - 1
        while j > i + 1 and not motion_valid(checker, P[i], P[j], step):
            j -= 1
        out.append(P[j])
        i = j
    P = out
    t_end = time.perf_counter() + budget_s
    for _ in range(4 * len(P) if max_tries is None else max_tries):
        if len(P) <= 2 or time.perf_counter() > t_end:
            break
        seg = np.array([np.linalg.norm(P[k + 1] - P[k]) for k in range(len(P) - 1)])
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        a, b = np.sort(rng.uniform(0, cum[-1], 2))
        ia, ib = int(np.searchsorted(cum, a, "right") - 1), int(np.searchsorted(cum, b, "right") - 1)
        ia, ib = min(ia, len(P) - 2), min(ib, len(P) - 2)
        if ib <= ia:
            continue
        qa = P[ia] + (P[ia + 1] - P[ia]) * ((a - cum[ia]) / max(seg[ia], 1e-12))
        qb = P[ib] + (P[ib + 1] - P[ib]) * ((b - cum[ib]) / max(seg[ib], 1e-12))
        if motion_valid(checker, qa, qb, step):
            P = P[: ia + 1] + [qa, qb] + P[ib + 1:]
    return np.array(P)


def smooth_corners(checker: CollisionChecker, path: np.ndarray, step: float, iterations: int = 2,
                   cut: float = 0.25) -> np.ndarray:
    """Round the path's corners by collision-checked corner cutting (Chaikin), ends kept.

    Each interior vertex v (between u and w) is replaced by ``a = v + cut (u - v)`` and
    ``b = v + cut (w - v)`` when the segment a-b is free (the other new pieces lie on already checked
    segments); otherwise the corner stays. Joint space, rad.
    """
    P = np.asarray(path, float)
    for _ in range(iterations):
        if len(P) <= 2:
            return P
        out = [P[0]]
        for k in range(1, len(P) - 1):
            v, w = P[k], P[k + 1]
            a, b = v + cut * (P[k - 1] - v), v + cut * (w - v)
            if motion_valid(checker, a, b, step):
                out += [a, b]
            else:
                out.append(v)
        out.append(P[-1])
        P = np.array(out)
    return P


def _describe(checker: CollisionChecker, q: np.ndarray) -> str:
    m = checker.model
    if np.any(q < m.q_min - 1e-9) or np.any(q > m.q_max + 1e-9):
        bad = [m.arm_joints[i] for i in np.flatnonzero((q < m.q_min - 1e-9) | (q > m.q_max + 1e-9))]
        return f"outside the joint limits of {', '.join(bad)}"
    cs = checker.contacts(q)
    return "; ".join(str(c) for c in cs[:3]) if cs else "valid"


def plan_free(model: RobotModel, q_start: np.ndarray, q_goal: np.ndarray, obstacles: Iterable[Box | dict] = (),
              planner: str = "RRTConnect", timeout_s: float = 1.0, *, checker: CollisionChecker | None = None,
              table_height: float | None = None, resolution: float = DEFAULT_RESOLUTION, simplify: bool = True,
              seed: int = 0) -> PlanResult:
    """A collision-free joint path from ``q_start`` to ``q_goal`` (n_arm,) rad among ``obstacles`` (world).

    ``checker`` (from :func:`studio.robot.collision.make_checker`) replaces ``obstacles``/``table_height``
    when given (reuse it across calls). The straight line is tried first; otherwise ``planner`` (one of
    :data:`PLANNERS`) searches for up to ``timeout_s`` s, then the path is shortcut and its corners
    smoothed (``simplify``). Only exact solutions count: ``ok`` is False with a message otherwise.
    """
    t0 = time.perf_counter()
    if planner not in PLANNERS:
        raise RobotError(f"unknown planner {planner!r}; use one of {', '.join(PLANNERS)}")
    if timeout_s <= 0:
        raise RobotError("timeout_s must be > 0 seconds")
    chk = checker if checker is not None else make_checker(model, obstacles, table_height=table_height)
    qs, qg = np.asarray(q_start, float), np.asarray(q_goal, float)
    n = model.n_arm
    if qs.shape != (n,) or qg.shape != (n,):
        raise RobotError(f"start and goal need {n} joint values for {model.name}, got {qs.shape} and {qg.shape}")

    def done(path: np.ndarray, ok: bool, msg: str, used: str) -> PlanResult:
        return PlanResult(np.asarray(path, float).reshape(-1, n), ok, msg, (time.perf_counter() - t0) * 1e3, used)

    if not chk.is_valid(qs):
        return done(qs[None], False, f"the start configuration is not free ({_describe(chk, qs)}); "
                    "move the robot out of collision or remove the obstacle", "")
    if not chk.is_valid(qg):
        return done(qs[None], False, f"the goal configuration is not free ({_describe(chk, qg)}); "
                    "move the target away from obstacles (e.g. raise the pre-grasp)", "")
    step = motion_step(model, resolution)
    if motion_valid(chk, qs, qg, step):
        return done(np.stack([qs, qg]), True, "straight line is free", "direct")

    path = _ompl_solve(model, chk, qs, qg, planner, timeout_s, resolution, seed)
    if path is None:
        return done(qs[None], False, f"{planner} found no collision-free path within {timeout_s:.2f} s; "
                    "raise the timeout, try another planner, or move obstacles / T_world_robot", planner)
    if simplify:
        rng = np.random.default_rng(seed)
        path = shortcut(chk, path, step, rng)
        path = smooth_corners(chk, path, step)
    return done(path, True, f"{planner}: {len(path)} waypoints", planner)


_OMPL_SEEDED = False


def _seed_ompl(ou, seed: int) -> None:
    """OMPL's global seed, once per process before its first planner (it cannot be set later): plans of
    the same inputs in a fresh process are then the same (benchmarks repeat)."""
    global _OMPL_SEEDED
    if not _OMPL_SEEDED:
        ou.RNG.setSeed(int(seed) + 1)      # 0 means "random" to OMPL
        _OMPL_SEEDED = True


def _ompl_solve(model: RobotModel, chk: CollisionChecker, qs: np.ndarray, qg: np.ndarray, planner: str,
                timeout_s: float, resolution: float, seed: int) -> np.ndarray | None:
    """Run one OMPL planner; returns the raw path (K, n) or None. All OMPL objects die with this call."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    _seed_ompl(ou, seed)
    n = model.n_arm
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(model.q_min[i]))
        bounds.setHigh(i, float(model.q_max[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    is_free = chk.is_free  # OMPL keeps states inside the joint bounds

    def valid(state) -> bool:  # noqa: ANN001 (an OMPL state)
        return is_free([state[i] for i in range(n)])

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution)
    start, goal = space.allocState(), space.allocState()
    for i in range(n):
        start[i], goal[i] = float(qs[i]), float(qg[i])
    ss.setStartAndGoalStates(start, goal)
    pl = getattr(og, planner)(si)
    if planner == "RRTstar":  # its default range (a fifth of the extent) wastes the time on rewiring checks
        pl.setRange(0.05 * float(np.linalg.norm(model.q_max - model.q_min)))
    ss.setPlanner(pl)
    try:
        ss.solve(float(timeout_s))
        if not ss.haveExactSolutionPath():
            return None
        p = ss.getSolutionPath()
        out = np.array([[p.getState(k)[i] for i in range(n)] for k in range(p.getStateCount())])
    finally:
        del ss, si, pl, start, goal
    out[0], out[-1] = qs, qg
    return out
