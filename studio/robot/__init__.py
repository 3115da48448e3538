"""The robot side of planning: models (Panda, UR5, any URDF), IK, collision checks, free-space planning,
time parameterisation, per-waypoint validity reports and whole sequences of end-effector segments.

Frames: world z up; ``T_world_robot`` places the robot base; end-effector targets are ``T_world_ee`` (4x4).
Units: metres, radians, seconds. Submodules load their heavy dependencies (placo, pinocchio, OMPL) on use:
``studio.robot.models`` alone imports none of them at import time.
"""

from studio.robot.models import (DEFAULT_TABLE_HEIGHT, GripperSpec, RobotError, RobotModel, default_T_world_robot,
                                 load_robot)

__all__ = ["DEFAULT_TABLE_HEIGHT", "GripperSpec", "RobotError", "RobotModel", "default_T_world_robot", "load_robot"]
