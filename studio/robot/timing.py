"""Time parameterisation of joint paths within per-joint velocity and acceleration limits.

A path (M, n) of joint waypoints (rad) becomes a smooth curve and a time law along it:

1. The polyline is resampled every ``max_spacing`` rad of arc length (its corners kept), and the points
   become the control points of a clamped cubic B-spline q(u) (scipy): C2, it starts and ends exactly at
   the path's ends and stays in the convex hull of each 4 consecutive control points, i.e. within a
   fraction of ``max_spacing`` of the (collision-checked) polyline even at its corners. Dense paths (IK
   along a demonstration) are thinned to that spacing, which also filters IK jitter.
2. Time-optimal speed along q(u) (TOPP by the classic numerical integration on a grid in u, in the square
   of the path speed x = u_dot^2): |q'(u) u_dot| <= v_lim and |q'(u) u_ddot + q''(u) u_dot^2| <= a_lim per
   joint, forward pass at maximal acceleration, backward pass at maximal deceleration, starting and ending
   at rest. ``v_lim = v_max * scale * seg_scale``, ``a_lim = a_max * scale * seg_scale`` (per input
   segment; a slower segment is entered by braking before it, never by a jump).
3. A final check of the sampled trajectory: if discretisation left any joint above its limits, time is
   stretched uniformly until none is.

The result is a dense sampling (K >= M) of a trajectory with continuous velocity; :meth:`Trajectory.sample`
evaluates it exactly at a fixed time step, :func:`resample` interpolates any samples.
Units: rad, rad/s, rad/s^2, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from studio.robot.models import RobotError


@dataclass
class Trajectory:
    """A timed joint trajectory sampled at K instants: ``t`` (K,) s, ``q`` (K, n) rad, ``qd`` (K, n) rad/s,
    ``qdd`` (K, n) rad/s^2; ``waypoint_t`` (M,): when it passes (closest to) each input waypoint."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    waypoint_t: np.ndarray
    #: per piece: (t0, grid times, grid u, u_dot, u_ddot, spline) for exact evaluation
    pieces: list = field(default_factory=list, repr=False)

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.t[-1]) if len(self.t) else 0.0

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact positions (L, n) rad and velocities (L, n) rad/s at ``times`` (L,) s (clipped to [0, T])."""
        tq = np.clip(np.atleast_1d(np.asarray(times, float)), 0.0, self.duration)
        if not self.pieces:
            return np.repeat(self.q[:1], len(tq), 0), np.zeros((len(tq), self.q.shape[1]))
        q = np.empty((len(tq), self.q.shape[1]))
        qd = np.empty_like(q)
        starts = np.array([p[0] for p in self.pieces])
        which = np.clip(np.searchsorted(starts, tq, side="right") - 1, 0, len(self.pieces) - 1)
        for i, (t0, tg, ug, sd, udd, spline) in enumerate(self.pieces):
            sel = which == i
            if not sel.any():
                continue
            tl = tq[sel] - t0
            k = np.clip(np.searchsorted(tg, tl, side="right") - 1, 0, len(tg) - 2)
            tau = tl - tg[k]
            uu = np.clip(ug[k] + sd[k] * tau + 0.5 * udd[k] * tau**2, ug[0], ug[-1])
            q[sel] = spline(uu)
            qd[sel] = spline.derivative(1)(uu) * (sd[k] + udd[k] * tau)[:, None]
        return q, qd

    def stretched(self, factor: float) -> Trajectory:
        """The same path run ``factor`` (>= 1) times slower (velocities / factor, accelerations / factor^2)."""
        f = float(factor)
        if f <= 0:
            raise RobotError(f"a time stretch must be > 0, got {factor}")
        pieces = [(t0 * f, tg * f, ug, sd / f, udd / f**2, sp) for t0, tg, ug, sd, udd, sp in self.pieces]
        return Trajectory(self.t * f, self.q, self.qd / f, self.qdd / f**2, self.waypoint_t * f, pieces)

    def sample(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t (L,), q (L, n))`` at a fixed step ``dt`` s (exact; the end time is the last sample)."""
        if dt <= 0:
            raise RobotError(f"the sampling step must be > 0 s, got {dt}")
        t = np.arange(0.0, self.duration, dt)
        if not len(t) or self.duration - t[-1] > 1e-9:
            t = np.append(t, self.duration)
        return t, self.at(t)[0]


def _control_points(path: np.ndarray, spacing: float, corner_deg: float = 20.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Control points along the polyline ``path`` (M, n) at (at most) ``spacing`` rad of arc length.

    Vertices where the path turns by more than ``corner_deg`` (over half a spacing) are kept; between them the polyline is
    resampled uniformly in arc length (denser paths are thinned: IK jitter would otherwise become large
    second derivatives). Returns (points (N, n), their arc length (N,), the input segment of each point,
    the arc length of each input waypoint (M,)).
    """
    d = np.diff(path, axis=0)
    seg_len = np.linalg.norm(d, axis=1)
    s_wp = np.concatenate([[0.0], np.cumsum(seg_len)])
    keep = [0]
    for i in [*_turns(path, spacing / 2, corner_deg), len(path) - 1]:
        if s_wp[i] - s_wp[keep[-1]] >= spacing / 2 or i == len(path) - 1:
            keep.append(i)
    if len(keep) > 2 and s_wp[keep[-1]] - s_wp[keep[-2]] < spacing / 2:
        keep.pop(-2)
    s_pts = [0.0]
    for i, j in zip(keep[:-1], keep[1:]):
        L = s_wp[j] - s_wp[i]
        k = max(1, int(np.ceil(L / spacing - 1e-9)))
        s_pts += (s_wp[i] + L * np.arange(1, k + 1) / k).tolist()
    s_pts = np.array(s_pts)
    pts = np.stack([np.interp(s_pts, s_wp, path[:, j]) for j in range(path.shape[1])], axis=1)
    seg = np.clip(np.searchsorted(s_wp, s_pts, side="right") - 1, 0, len(path) - 2)
    return pts, s_pts, seg, s_wp


def _drop_duplicates(path: np.ndarray, seg_scale: np.ndarray | None, tol: float = 1e-9
                     ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Path without repeated consecutive waypoints; seg_scale kept per remaining segment; map old -> new."""
    keep = [0]
    for i in range(1, len(path)):
        if np.linalg.norm(path[i] - path[keep[-1]]) > tol:
            keep.append(i)
    new_index = np.searchsorted(keep, np.arange(len(path)), side="right") - 1
    if seg_scale is None:
        return path[keep], None, new_index
    # a kept segment (keep[j] -> keep[j+1]) takes the slowest scale of the input segments it covers
    ss = np.array([seg_scale[keep[j]:keep[j + 1]].min() for j in range(len(keep) - 1)]) if len(keep) > 1 else None
    return path[keep], ss, new_index


def _turns(P: np.ndarray, window: float, min_deg: float) -> list[int]:
    """Interior vertices where the path turns by more than ``min_deg``, measured between the directions
    over ``window`` rad of arc length before and after (so tiny, noisy steps do not count); one vertex
    per run of such vertices (where its adjacent segments turn most)."""
    if len(P) < 3:
        return []
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    idx = np.arange(1, len(P) - 1)
    back = np.clip(np.searchsorted(s, s[idx] - window, side="right") - 1, 0, None)
    ahead = np.clip(np.searchsorted(s, s[idx] + window, side="left"), None, len(P) - 1)
    d1, d2 = P[idx] - P[back], P[ahead] - P[idx]
    n1, n2 = np.linalg.norm(d1, axis=1), np.linalg.norm(d2, axis=1)
    c = np.einsum("ij,ij->i", d1, d2) / np.maximum(n1 * n2, 1e-300)
    flag = (c < np.cos(np.deg2rad(min_deg))) & (n1 > 1e-9) & (n2 > 1e-9)
    # the vertex of a flagged run is where the adjacent segments turn most (the cusp itself)
    d = np.diff(P, axis=0)
    nd = np.linalg.norm(d, axis=1)
    c_local = np.einsum("ij,ij->i", d[:-1], d[1:]) / np.maximum(nd[:-1] * nd[1:], 1e-300)
    out: list[int] = []
    k = 0
    while k < len(idx):
        if not flag[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(idx) and flag[j + 1]:
            j += 1
        out.append(int(idx[k + int(np.argmin(c_local[k:j + 1] + 1e-3 * c[k:j + 1]))]))
        k = j + 1
    return out


def time_parameterize_full(path: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, scale: float = 1.0,
                           seg_scale: np.ndarray | None = None, *, max_spacing: float = 0.05,
                           grid_per_span: int = 6, cusp_angle_deg: float = 120.0) -> Trajectory:
    """The :class:`Trajectory` through ``path`` (M, n) rad, at rest at both ends, within the scaled limits.

    ``v_max``/``a_max`` (n,) rad/s, rad/s^2; ``scale`` in (0, 1]; ``seg_scale`` (M-1,) in (0, 1] per input
    segment (e.g. 0.2 on a final approach). ``max_spacing`` (rad): control-point spacing of the smoothing
    spline (the curve stays within about a third of it from the polyline); ``grid_per_span``: TOPP grid
    points per spline span. Where the path turns back by more than ``cusp_angle_deg`` (e.g. down to a
    grasp and up again) the arm stops: the path is timed in pieces, joined at rest.
    """
    P = np.asarray(path, dtype=float)
    if P.ndim != 2 or len(P) < 1:
        raise RobotError(f"a path must be (M, n) joint positions, got shape {P.shape}")
    n = P.shape[1]
    v_max = np.broadcast_to(np.asarray(v_max, float), (n,))
    a_max = np.broadcast_to(np.asarray(a_max, float), (n,))
    if not 0 < scale <= 1:
        raise RobotError(f"the speed scaling must be in (0, 1], got {scale}")
    if np.any(v_max <= 0) or np.any(a_max <= 0):
        raise RobotError("joint velocity and acceleration limits must be > 0")
    ss_in = None
    if seg_scale is not None:
        ss_in = np.asarray(seg_scale, float).reshape(-1)
        if len(ss_in) != max(len(P) - 1, 0):
            raise RobotError(f"seg_scale needs one value per segment ({len(P) - 1}), got {len(ss_in)}")
        if np.any(ss_in <= 0) or np.any(ss_in > 1):
            raise RobotError("every seg_scale value must be in (0, 1]")
    P2, ss2, old_to_new = _drop_duplicates(P, ss_in)
    if len(P2) < 2:
        z = np.zeros((1, n))
        return Trajectory(np.zeros(1), P2[:1].copy(), z, z.copy(), np.zeros(len(P)), [])
    if ss2 is None:
        ss2 = np.ones(len(P2) - 1)
    cuts = [0, *_turns(P2, max_spacing, cusp_angle_deg), len(P2) - 1]
    ts, qs, qds, qdds, wps, pieces = [], [], [], [], [], []
    t0 = 0.0
    for a, b in zip(cuts[:-1], cuts[1:]):
        t, q, qd, qdd, wp_t, exact = _topp_piece(P2[a:b + 1], ss2[a:b], v_max, a_max, scale, max_spacing,
                                                 grid_per_span)
        pieces.append((t0, *exact))
        first = 0 if not ts else 1  # the junction sample is shared
        ts.append(t[first:] + t0)
        qs.append(q[first:])
        qds.append(qd[first:])
        qdds.append(qdd[first:])
        wps.append(wp_t[first:] + t0)
        t0 += float(t[-1])
    wp_all = np.concatenate(wps)
    return Trajectory(t=np.concatenate(ts), q=np.concatenate(qs), qd=np.concatenate(qds),
                      qdd=np.concatenate(qdds), waypoint_t=wp_all[old_to_new], pieces=pieces)


def _topp_piece(P: np.ndarray, ss: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, scale: float,
                max_spacing: float, grid_per_span: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple]:
    """TOPP of one piece (no cusp): ``(t, q, qd, qdd, waypoint_t, exact)``, at rest at both ends.

    ``exact`` = (grid times, grid u, u_dot, u_ddot, spline): u_ddot is constant on each grid interval."""
    from scipy.interpolate import BSpline

    C, s_ctrl, seg_of_ctrl, s_wp = _control_points(P, max_spacing)
    if len(C) < 4:  # a cubic needs 4 control points: split further
        C, s_ctrl, seg_of_ctrl, s_wp = _control_points(P, float(s_wp[-1]) / 3.01)
    N, k = len(C), 3
    n_spans = N - k
    knots = np.concatenate([np.zeros(k), np.arange(n_spans + 1, dtype=float), np.full(k, float(n_spans))])
    spline = BSpline(knots, C, k)
    d1, d2 = spline.derivative(1), spline.derivative(2)
    K = max(grid_per_span * n_spans, 40) + 1
    u = np.linspace(0.0, float(n_spans), K)
    du = float(u[1] - u[0])
    um = 0.5 * (u[1:] + u[:-1])
    q, q1, q2 = spline(u), d1(u), d2(u)
    m1, m2 = d1(um), d2(um)

    # limits per grid point: the input segment of the control point whose Greville abscissa precedes u
    greville = np.array([knots[i + 1:i + k + 1].mean() for i in range(N)])
    ctrl_at = np.clip(np.searchsorted(greville, u, side="right") - 1, 0, N - 2)
    # 0.5 % below the limits: the grid's tolerance (1.0005) and finite differences stay under them
    fac = 0.995 * scale * ss[np.clip(seg_of_ctrl[ctrl_at + 1], 0, len(ss) - 1)]
    v_lim = fac[:, None] * v_max[None]
    a_lim = fac[:, None] * a_max[None]
    v_lim_i = np.minimum(v_lim[1:], v_lim[:-1])  # per interval
    a_lim_i = np.minimum(a_lim[1:], a_lim[:-1])

    # maximum velocity curve (in x = u_dot^2): velocity part and acceleration part
    absq1 = np.abs(q1)
    eps = 1e-9
    moving = absq1 > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        x_vel = np.where(absq1 > eps, (v_lim / absq1) ** 2, np.inf).min(axis=1)
        alpha = np.where(moving, a_lim / absq1, np.inf)   # u_ddot in [-alpha - beta x, alpha - beta x]
        beta = np.where(moving, q2 / np.where(moving, q1, 1.0), 0.0)
        x_still = np.where(~moving & (np.abs(q2) > eps), a_lim / np.abs(q2), np.inf).min(axis=1)
        # a non-empty u_ddot interval: (beta_i - beta_j) x <= alpha_i + alpha_j for every pair i, j
        db = beta[:, :, None] - beta[:, None, :]
        sa = alpha[:, :, None] + alpha[:, None, :]
        x_acc = np.where(db > eps, sa / np.where(db > eps, db, 1.0), np.inf).reshape(K, -1).min(axis=1)
    x_lim = np.minimum(np.minimum(x_vel, x_acc), x_still)
    x_lim[0] = x_lim[-1] = 0.0
    al, be = np.minimum(alpha, 1e300).tolist(), beta.tolist()
    two_du = 2.0 * du
    x_floor = 1e-12  # never exactly at rest inside a piece (finite time per grid step)

    def passes(lim: np.ndarray) -> np.ndarray:
        """Backward first (the controllable upper bound: the largest x at each grid point from which the arm
        can still brake to rest at the end within the limits), then forward at the hardest acceleration that
        stays under it. In this order the forward pass never overshoots into a state from which even its
        hardest acceleration ends below rest (it did the other way round: one grid step then took 1e5 s)."""
        mvc = lim.tolist()
        bwd = [0.0] * K
        for kk in range(K - 1, 0, -1):  # brake: the largest x at kk-1 from which x at kk is reached
            x = bwd[kk]
            best = mvc[kk - 1]
            for a, b in zip(al[kk - 1], be[kk - 1]):
                c = 1.0 - two_du * b
                if c > 0:
                    best = min(best, (x + two_du * a) / c)
            for a, b in zip(al[kk], be[kk]):
                best = min(best, x + two_du * (a + b * x))
            bwd[kk - 1] = max(x_floor, best)
        fwd = [0.0] * K
        for kk in range(K - 1):  # accelerate as hard as the limits at both ends of the interval allow
            x = fwd[kk]
            umax = min(a - b * x for a, b in zip(al[kk], be[kk]))
            for a, b in zip(al[kk + 1], be[kk + 1]):
                c = 1.0 + two_du * b
                if c > 0:
                    umax = min(umax, (a - b * x) / c)
            fwd[kk + 1] = max(x_floor, min(bwd[kk + 1], x + two_du * umax))
        xs = np.array(fwd)
        xs[0] = xs[-1] = 0.0
        return xs

    def ratios(xs: np.ndarray) -> np.ndarray:
        """Per interval: the largest (limit use) in units of x, at its start, middle and end."""
        udd = np.diff(xs) / two_du
        xm = 0.5 * (xs[1:] + xs[:-1])
        acc = np.maximum.reduce([np.abs(q1[:-1] * udd[:, None] + q2[:-1] * xs[:-1, None]),
                                 np.abs(m1 * udd[:, None] + m2 * xm[:, None]),
                                 np.abs(q1[1:] * udd[:, None] + q2[1:] * xs[1:, None])])
        ra = np.max(acc / a_lim_i, axis=1)
        rv = np.max(np.abs(m1) * np.sqrt(xm)[:, None] / v_lim_i, axis=1) ** 2
        return np.maximum(ra, rv)

    xs = passes(x_lim)
    for _ in range(6):  # tighten the limit curve where the grid let the limits be exceeded in between
        r = ratios(xs)
        bad = np.flatnonzero(r > 1.0005)
        if not len(bad):
            break
        x_lim[bad] = np.minimum(x_lim[bad], xs[bad] / r[bad])
        x_lim[bad + 1] = np.minimum(x_lim[bad + 1], xs[bad + 1] / r[bad])
        xs = passes(x_lim)
    stretch = float(np.sqrt(max(1.0, ratios(xs).max() * 1.0005)))

    sd = np.sqrt(xs)
    denom = sd[:-1] + sd[1:]
    t = np.concatenate([[0.0], np.cumsum(two_du / np.maximum(denom, 1e-12))]) * stretch
    udd = np.concatenate([np.diff(xs) / two_du, [0.0]])
    qd = q1 * sd[:, None] / stretch
    qdd = (q1 * udd[:, None] + q2 * xs[:, None]) / stretch**2
    wp_t = np.interp(np.interp(s_wp, s_ctrl, greville), u, t)
    return t, q, qd, qdd, wp_t, (t, u, sd / stretch, udd / stretch**2, spline)


def time_parameterize(path: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, scale: float = 1.0,
                      seg_scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(times (K,) s, positions (K, n) rad)``: the dense samples of :func:`time_parameterize_full`.

    ``path`` (M, n) rad; ``v_max``/``a_max`` (n,) rad/s, rad/s^2; ``scale`` in (0, 1]; ``seg_scale``
    (M-1,) per-segment factors in (0, 1]. Starts and ends at rest, velocity continuous (K >= M).
    """
    tr = time_parameterize_full(path, v_max, a_max, scale, seg_scale)
    return tr.t, tr.q


def resample(times: np.ndarray, positions: np.ndarray, dt: float, velocities: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Positions at a fixed step ``dt`` (s) from samples ``times`` (K,) s, ``positions`` (K, n) rad.

    With ``velocities`` (K, n) rad/s (e.g. ``Trajectory.qd``): a cubic Hermite through them; otherwise a C2
    cubic spline clamped at rest at both ends. Both have continuous velocity; on the dense samples of
    :func:`time_parameterize` they stay within micro-radians of the trajectory, their acceleration within
    ~10-20 % of it where the time-optimal acceleration switches (:meth:`Trajectory.sample` is exact).
    Returns ``(t (L,), q (L, n))`` with t = t0, t0 + dt, ... and the last sample at the end time.
    """
    from scipy.interpolate import CubicHermiteSpline, CubicSpline

    if dt <= 0:
        raise RobotError(f"the resampling step must be > 0 s, got {dt}")
    t = np.asarray(times, float)
    q = np.asarray(positions, float)
    if len(t) < 2 or t[-1] <= t[0]:
        return t[:1].copy(), q[:1].copy()
    keep = np.concatenate([[True], np.diff(t) > 1e-12])
    t, q = t[keep], q[keep]
    v = None if velocities is None else np.asarray(velocities, float)[keep]
    t_new = np.arange(t[0], t[-1], dt)
    if t[-1] - t_new[-1] > 1e-9:
        t_new = np.append(t_new, t[-1])
    if len(t) < 3:
        return t_new, q[0] + (q[-1] - q[0]) * ((t_new - t[0]) / (t[-1] - t[0]))[:, None]
    if v is not None:
        return t_new, CubicHermiteSpline(t, q, v, axis=0)(t_new)
    return t_new, CubicSpline(t, q, axis=0, bc_type="clamped")(t_new)
