"""The grasp-point trajectory: the hand's grasp point per frame in 3D (world, metres), cleaned, smoothed and
cut into phases.

Modules: :mod:`.settings` (:class:`TrajectorySettings`), :mod:`.hand_point` (the point from the hand's 3D
keypoints where trusted, else the detector's), :mod:`.part` (carrying the point with a held hinged part),
:mod:`.build` (lifting, jumps, smoothing, phases: :func:`build_trajectory`). ``studio.perception.trajectory``
keeps every name the single module had.
"""

from studio.perception.trajectory.build import (Trajectory, build_trajectory, drop_jumps, image_point, lift, phases,
                                                segments, smooth, smooth_windows, with_hand_points)
from studio.perception.trajectory.hand_point import HandPoints, bridged_offset, hand_points, keypoint_trust
from studio.perception.trajectory.part import (_PART_MEMO, _follow_part_memo, _part_key, _robust_angles,
                                               follow_part, in_box_fraction)
from studio.perception.trajectory.settings import TrajectorySettings

__all__ = ["HandPoints", "Trajectory", "TrajectorySettings", "_PART_MEMO", "_follow_part_memo", "_part_key",
           "_robust_angles", "bridged_offset", "build_trajectory", "drop_jumps", "follow_part", "hand_points",
           "image_point", "in_box_fraction", "keypoint_trust", "lift", "phases", "segments", "smooth",
           "smooth_windows", "with_hand_points"]
