"""Collision checks of the robot (pinocchio geometry + coal) against itself, the table, boxes and points.

Frames: obstacles are given in the world (``Box.center`` m, ``Box.R`` world-from-box rotation, ``Box.size``
full edge lengths m; points (P, 3) m); the checker moves them into the robot base frame once with
``model.T_world_robot``. Arm configurations ``q`` are (n_arm,) rad.

Self-collision pairs: every pair of collision geometries of different links, minus the model's
``srdf_disabled_pairs`` (SRDF, adjacent links, pairs touching at home). The fingers are locked at one
opening during a check. Geometry fixed to the base (e.g. ``panda_link0``) is never checked against
obstacles: it cannot move, and it rests on the table; :attr:`CollisionChecker.static_contacts` lists
obstacles that it penetrates (the base is placed inside something).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from studio.robot.models import RobotError, RobotModel
from studio.transforms import invert


@dataclass(frozen=True)
class Box:
    """An oriented box obstacle in the world: ``center`` (3,) m, full ``size`` (3,) m, rotation ``R`` (3,3)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    R: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    name: str = "box"

    @staticmethod
    def from_any(b: Box | dict, default_name: str = "box") -> Box:
        """A :class:`Box` from itself or a dict ``{center, size, R?, name?}`` (world, m)."""
        if isinstance(b, Box):
            return b
        try:
            c = tuple(float(v) for v in b["center"])
            s = tuple(float(v) for v in b["size"])
            R = np.asarray(b.get("R", np.eye(3)), dtype=float).reshape(3, 3)
        except (KeyError, TypeError, ValueError) as e:
            raise RobotError(f"an obstacle needs center (3,), size (3,) and optionally R (3x3): {e}") from e
        if len(c) != 3 or len(s) != 3 or min(s) <= 0:
            raise RobotError(f"obstacle {b.get('name', default_name)!r}: center and size must have 3 values, size > 0")
        return Box(c, s, tuple(map(tuple, R)), str(b.get("name", default_name)))  # type: ignore[arg-type]

    def T_world_box(self) -> np.ndarray:
        """Pose (4x4) of the box centre in the world."""
        T = np.eye(4)
        T[:3, :3] = np.asarray(self.R, dtype=float)
        T[:3, 3] = self.center
        return T


def table_box(table_height: float, center_xy: Sequence[float] = (0.0, 0.0), size_xy: Sequence[float] = (1.6, 1.2),
              thickness: float = 0.05, name: str = "table") -> Box:
    """The table top as a box whose upper face is at ``z = table_height`` (world, m)."""
    return Box((float(center_xy[0]), float(center_xy[1]), table_height - thickness / 2),
               (float(size_xy[0]), float(size_xy[1]), thickness), name=name)


@dataclass
class Contact:
    """A colliding pair: robot link ``a`` and robot link or obstacle ``b`` (names)."""

    a: str
    b: str
    self_collision: bool

    def __str__(self) -> str:
        return f"{self.a} touches {self.b}"


@dataclass
class CollisionChecker:
    """Checks arm configurations of ``model`` against itself and the given obstacles. Not thread-safe.

    Build one with :func:`make_checker`. ``n_pairs`` pairs are tested per check (self + robot/obstacles);
    :meth:`is_valid` culls them by bounding boxes first (pinocchio's broad phase), :meth:`contacts` tests all.
    """

    model: RobotModel
    pin_model: object
    geom: object
    data: object
    gdata: object
    q_full: np.ndarray
    arm_idx: np.ndarray
    pair_names: list[tuple[str, str, bool]]
    broadphase: object = None
    static_contacts: list[Contact] = field(default_factory=list)

    @property
    def n_pairs(self) -> int:
        """Number of geometry pairs tested per check."""
        return len(self.pair_names)

    def _full(self, q: np.ndarray) -> np.ndarray:
        qf = self.q_full.copy()
        qf[self.arm_idx] = q
        return qf

    def is_valid(self, q: np.ndarray) -> bool:
        """True if ``q`` (n_arm,) rad is inside the joint limits and collides with nothing."""
        import pinocchio as pin

        q = np.asarray(q, dtype=float)
        m = self.model
        if not ((q >= m.q_min - 1e-9).all() and (q <= m.q_max + 1e-9).all()):
            return False
        return self.is_free(q)

    def is_free(self, q: np.ndarray) -> bool:
        """True if ``q`` (n_arm,) rad collides with nothing (joint limits not checked: for planners)."""
        import pinocchio as pin

        qf = self.q_full.copy()
        qf[self.arm_idx] = q
        if self.broadphase is not None:
            return not pin.computeCollisions(self.pin_model, self.data, self.broadphase, qf, True)
        return not pin.computeCollisions(self.pin_model, self.data, self.geom, self.gdata, qf, True)

    def contacts(self, q: np.ndarray) -> list[Contact]:
        """Every colliding pair at ``q`` (n_arm,) rad (one entry per link pair)."""
        import pinocchio as pin

        pin.computeCollisions(self.pin_model, self.data, self.geom, self.gdata, self._full(np.asarray(q, float)), False)
        out, seen = [], set()
        for k, r in enumerate(self.gdata.collisionResults):
            if r.isCollision():
                a, b, is_self = self.pair_names[k]
                if (a, b) not in seen:
                    seen.add((a, b))
                    out.append(Contact(a, b, is_self))
        return out

    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World pose (4x4) of every robot frame at ``q`` (n_arm,) rad (for drawing and debugging)."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.pin_model, self.data, self._full(np.asarray(q, float)))
        T_wr = self.model.T_world_robot
        return {f.name: T_wr @ self.data.oMf[i].homogeneous for i, f in enumerate(self.pin_model.frames)}


@functools.lru_cache(maxsize=8)
def _robot_geometry(urdf_text: str) -> tuple[object, object]:
    """pinocchio model and collision geometry of a URDF (cached; callers copy the geometry model)."""
    import pinocchio as pin

    try:
        pm = pin.buildModelFromXML(urdf_text)
        return pm, pin.buildGeomFromUrdfString(pm, urdf_text, pin.GeometryType.COLLISION)
    except Exception as e:  # pinocchio raises ValueError / RuntimeError
        raise RobotError(f"the collision model does not load: {e}") from e


def make_checker(model: RobotModel, obstacles: Iterable[Box | dict] = (), table_height: float | None = None,
                 points: np.ndarray | None = None, point_radius: float = 0.01, octree_resolution: float | None = None,
                 gripper_opening_m: float | None = None, margin_m: float = 0.0, self_collision: bool = True
                 ) -> CollisionChecker:
    """A :class:`CollisionChecker` for ``model`` among obstacles given in the world.

    ``obstacles``: boxes (:class:`Box` or ``{center, size, R?, name?}``); ``table_height`` adds the table top
    (:func:`table_box`) around the origin. ``points`` (P, 3) world: a point cloud checked as spheres of
    ``point_radius`` m (up to 64 points), else as a coal octree with cells of ``octree_resolution`` m
    (default ``2 * point_radius``; ~10 ms to build for 8000 points, a check then costs ~80 us). ``gripper_opening_m``: where the fingers are locked (default fully open).
    ``margin_m``: extra clearance (m) demanded between the robot and obstacles (not for self-collision).
    """
    import coal
    import pinocchio as pin

    pm, base_geom = _robot_geometry(model.urdf_text)
    geom = base_geom.copy()  # shares the (read-only) meshes: building from the URDF costs ~20 ms
    link_of = [pm.frames[g.parentFrame].name for g in geom.geometryObjects]
    robot_geoms = list(range(len(geom.geometryObjects)))
    moving = [i for i in robot_geoms if geom.geometryObjects[i].parentJoint != 0]

    q_full = pin.neutral(pm)
    opening = model.gripper.max_opening_m if gripper_opening_m is None else gripper_opening_m
    for name, v in model.joint_positions(model.q_home, opening).items():
        if pm.existJointName(name):
            j = pm.joints[pm.getJointId(name)]
            if j.nq == 1:
                q_full[j.idx_q] = v
    arm_idx = np.array([pm.joints[pm.getJointId(n)].idx_q for n in model.arm_joints])

    pair_names: list[tuple[str, str, bool]] = []
    if self_collision:
        disabled = {frozenset(p) for p in model.srdf_disabled_pairs}
        for i in robot_geoms:
            for j in robot_geoms:
                if j <= i:
                    continue
                gi, gj = geom.geometryObjects[i], geom.geometryObjects[j]
                a, b = link_of[i], link_of[j]
                if a == b or gi.parentJoint == gj.parentJoint or frozenset((a, b)) in disabled:
                    continue
                geom.addCollisionPair(pin.CollisionPair(i, j))
                pair_names.append((a, b, True))

    T_rw = invert(model.T_world_robot)
    boxes = [Box.from_any(b, f"box{k}") for k, b in enumerate(obstacles)]
    if table_height is not None:
        boxes.append(table_box(table_height))
    obst: list[tuple[int, str]] = []
    for b in boxes:
        g = pin.GeometryObject(b.name, 0, pin.SE3(T_rw @ b.T_world_box()), coal.Box(*b.size))
        obst.append((geom.addGeometryObject(g), b.name))
    if points is not None and len(points):
        P = np.asarray(points, dtype=float).reshape(-1, 3) @ T_rw[:3, :3].T + T_rw[:3, 3]
        cell = octree_resolution if octree_resolution else (2 * point_radius if len(P) > 64 else None)
        if cell:
            tree = coal.makeOctree(P, float(cell))
            tree.computeLocalAABB()
            obst.append((geom.addGeometryObject(pin.GeometryObject("points", 0, pin.SE3.Identity(), tree)), "points"))
        else:
            for k, p in enumerate(P):
                g = pin.GeometryObject(f"point{k}", 0, pin.SE3(np.eye(3), p), coal.Sphere(point_radius))
                obst.append((geom.addGeometryObject(g), "points"))
    n_self = len(pair_names)
    for oi, oname in obst:
        for i in moving:
            geom.addCollisionPair(pin.CollisionPair(i, oi))
            pair_names.append((link_of[i], oname, False))

    data, gdata = pm.createData(), pin.GeometryData(geom)
    for k in range(n_self, len(pair_names)):
        gdata.collisionRequests[k].security_margin = margin_m
    # AABB culling before the narrow phase: ~10 us instead of ~70 us per check for the Panda (same answers)
    broadphase = pin.BroadPhaseManager_NaiveCollisionManager(pm, geom, gdata) if pair_names else None
    checker = CollisionChecker(model, pm, geom, data, gdata, q_full, arm_idx, pair_names, broadphase)

    # static contacts: the fixed base geometry against obstacles (the table top under the base is expected)
    static_geom = [i for i in robot_geoms if geom.geometryObjects[i].parentJoint == 0]
    if static_geom and obst:
        pin.updateGeometryPlacements(pm, data, geom, gdata, q_full)
        for oi, oname in obst:
            if oname == "table":
                continue
            for i in static_geom:
                req, res = coal.CollisionRequest(), coal.CollisionResult()
                Ti, To = gdata.oMg[i], gdata.oMg[oi]
                if coal.collide(geom.geometryObjects[i].geometry, coal.Transform3s(Ti.rotation, Ti.translation),
                                geom.geometryObjects[oi].geometry, coal.Transform3s(To.rotation, To.translation),
                                req, res):
                    checker.static_contacts.append(Contact(link_of[i], oname, False))
    return checker
