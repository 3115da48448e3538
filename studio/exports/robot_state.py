"""The robot's state over time for the recording exports (MCAP, rosbag2, rerun): joint positions sampled at a
fixed rate, from MuJoCo's simulation of the plan (measured joints) or from the plan itself, and the URDF link
frames at those positions (forward kinematics with pinocchio, the library the planner already uses).

Times in s from the plan start; joints rad (prismatic m); frames as 4x4 ``T_parent_child`` per URDF joint
(``T_parent_child`` maps child-link coordinates to parent-link coordinates), the root link placed in the world
by the plan's ``T_world_robot``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from studio.exports.plan_files import _plan_arrays

RATE_HZ = 50.0   # joint states / TF per second: smooth in a viewer, ~50x fewer messages than MuJoCo's 2 ms steps


@dataclass
class RobotStates:
    """Joint positions over time. ``times`` (S,) s; ``names`` every moving joint (arm, then gripper fingers,
    mimic joints included); ``positions`` (S, n); ``source`` "simulated" (MuJoCo) or "planned"."""

    times: np.ndarray
    names: list[str]
    positions: np.ndarray
    source: str


def _grid(t_end: float, rate_hz: float) -> np.ndarray:
    return np.arange(0.0, float(t_end) + 1e-9, 1.0 / rate_hz)


def planned_states(plan: dict, rate_hz: float = RATE_HZ) -> RobotStates:
    """The plan's commanded joints (arm, and the fingers from the 0..1 gripper command), linearly interpolated."""
    from studio.robot.models import load_robot

    names, t, q, g = _plan_arrays(plan)
    grip = load_robot(str(plan.get("robot") or "panda")).gripper
    ts = _grid(t[-1], rate_hz)
    arm = np.stack([np.interp(ts, t, q[:, i]) for i in range(len(names))], 1)
    gk = np.interp(ts, t, g)
    fingers = [o + (c - o) * gk for o, c in zip(grip.open, grip.closed, strict=True)]
    pos = np.concatenate([arm, np.stack(fingers, 1)], 1) if fingers else arm
    return RobotStates(ts, names + list(grip.joints), pos, "planned")


def simulated_states(plan: dict, run, rate_hz: float = RATE_HZ) -> RobotStates:
    """MuJoCo's measured arm and finger joints of ``run`` (:class:`studio.sim.execute.SimRun`, the plan and the
    hold after it), sampled at ``rate_hz`` (nearest earlier physics step)."""
    from studio.robot.models import load_robot

    names = [str(n) for n in plan["joint_names"]]
    grip = load_robot(str(plan.get("robot") or "panda")).gripper
    ts = _grid(run.t[-1], rate_hz)
    ts = ts[ts >= run.t[0]]
    k = np.clip(np.searchsorted(run.t, ts, side="right") - 1, 0, len(run.t) - 1)
    pos = run.q_arm[k]
    fingers = list(grip.joints)[: run.gripper_q.shape[1]]
    if fingers:
        pos = np.concatenate([pos, run.gripper_q[k][:, : len(fingers)]], 1)
    return RobotStates(ts, names + fingers, pos, "simulated")


class LinkFrames:
    """Forward kinematics of a URDF: for a joint configuration, ``T_parent_child`` of every URDF joint."""

    def __init__(self, urdf_path: str | Path):
        import pinocchio as pin

        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.data = self.model.createData()
        root = ET.parse(str(urdf_path)).getroot()
        self.edges: list[tuple[str, str]] = []
        for j in root.iter("joint"):
            parent, child = j.find("parent"), j.find("child")
            if parent is not None and child is not None:
                self.edges.append((str(parent.get("link")), str(child.get("link"))))
        links = {c for _p, c in self.edges}
        first = root.find("link")
        self.root_link: str = next((p for p, _c in self.edges if p not in links),
                                   str(first.get("name")) if first is not None else "base_link")
        self._frame = {f.name: i for i, f in enumerate(self.model.frames)}
        self.edges = [(p, c) for p, c in self.edges if p in self._frame and c in self._frame]

    def configuration(self, names: list[str], values: np.ndarray) -> np.ndarray:
        """pinocchio's configuration vector from joint ``values`` by ``names`` (others at 0; continuous joints
        as cos/sin)."""
        import pinocchio as pin

        q = pin.neutral(self.model)
        by = dict(zip(names, (float(v) for v in values), strict=True))
        for jid in range(1, self.model.njoints):
            name = self.model.names[jid]
            if name not in by:
                continue
            j = self.model.joints[jid]
            if j.nq == 1:
                q[j.idx_q] = by[name]
            elif j.nq == 2:
                q[j.idx_q:j.idx_q + 2] = np.cos(by[name]), np.sin(by[name])
        return q

    def transforms(self, names: list[str], values: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
        """(parent link, child link, 4x4 ``T_parent_child``) for every URDF joint at ``values``."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.model, self.data, self.configuration(names, values))
        T = {n: self.data.oMf[i].homogeneous for n, i in self._frame.items()}
        return [(p, c, np.linalg.solve(T[p], T[c])) for p, c in self.edges]
