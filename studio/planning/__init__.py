"""Planning a demonstration for a robot: retargeting the human's grasp-point path to end-effector
segments (:mod:`~studio.planning.retarget`), then IK, free-space OMPL motions, timing and the validity
report (:mod:`~studio.planning.plan`). The robot models, IK and motion planners it uses are in
:mod:`studio.robot`; grasp proposals in :mod:`studio.grasps`.

Frames: world z up (metres); joint positions in radians; times in seconds from the plan's start.
"""

from studio.planning.plan import PLAN_VERSION, Plan, PlanSettings, plan_demo, plan_extraction

__all__ = ["PLAN_VERSION", "Plan", "PlanSettings", "plan_demo", "plan_extraction"]
