"""The hand in 3D: keypoints lifted with depth (:mod:`.lift`) and the hand-to-gripper mapping (:mod:`.gripper`)."""

from studio.perception.handpose.gripper import GripperPose, GripperSettings, hand_to_gripper
from studio.perception.handpose.lift import HandPose3D, KeypointSource, LiftSettings, lift_sequence

__all__ = ["GripperPose", "GripperSettings", "HandPose3D", "KeypointSource", "LiftSettings", "hand_to_gripper",
           "lift_sequence"]
