"""Physics simulation of a robot plan in the demonstration's scene (MuJoCo).

``build_sim_scene`` (scene.py) makes the scene: table, the object as a free rigid body, the robot from its
URDF with position-servoed joints; ``execute`` (execute.py) runs a joint-space plan and records what
happened; ``judge`` (verdict.py) turns the record into metrics, a success flag and reasons.
World z up, metres, radians, seconds.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.sim.execute import SimRun, execute  # noqa: E402
from studio.sim.scene import SimScene, build_sim_scene  # noqa: E402

__all__ = ["SimRun", "SimScene", "build_sim_scene", "execute"]
