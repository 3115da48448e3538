"""The hand-pose stage of the extraction: per frame, the hand's keypoints in 3D and the gripper read from them.

Input: per frame the 2D keypoints (21, 2) px of the detected hand (or None) and its handedness; the
depth frames; the camera. Output: :class:`HandPoses`, per frame the lifted keypoints
(:func:`studio.perception.handpose.lift.lift_sequence`) and the gripper pose
(:func:`studio.perception.handpose.gripper.hand_to_gripper`) in the world frame (z up, metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.perception.handpose.gripper import GripperPose, GripperSettings, hand_to_gripper
from studio.perception.handpose.lift import HandPose3D, KeypointSource, LiftSettings, lift_sequence


class HandPoseSettings(BaseModel):
    """The hand's keypoints in 3D and the hand-to-gripper mapping."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = Field(True, description="lift the hand's keypoints (when the detector gives them) and read "
                          "a gripper pose from them")
    lift: LiftSettings = Field(default_factory=LiftSettings)
    gripper: GripperSettings = Field(default_factory=GripperSettings)


@dataclass
class HandPoses:
    """Per frame: ``keypoints_px`` (21, 2) or None, ``pose3d`` :class:`HandPose3D` or None, ``gripper``
    :class:`GripperPose` (world) or None."""

    keypoints_px: list[np.ndarray | None]
    pose3d: list[HandPose3D | None]
    gripper: list[GripperPose | None]

    def __len__(self) -> int:
        return len(self.keypoints_px)

    def frame_json(self, k: int) -> dict[str, Any] | None:
        if self.keypoints_px[k] is None:
            return None
        p, g = self.pose3d[k], self.gripper[k]
        out: dict[str, Any] = {"keypoints_px": np.round(self.keypoints_px[k], 2).tolist()}
        out.update(p.to_json() if p is not None else {"world": None, "source": None})
        out["gripper"] = None if g is None else g.to_json()
        return out

    def to_json(self) -> dict[str, Any]:
        """``{"frames": [...], "sources": {code: name}}``; a frame is None or ``{"keypoints_px", "world" (21
        points or None each), "source" (21 :class:`KeypointSource` codes), "gripper"}``."""
        return {"frames": [self.frame_json(k) for k in range(len(self))],
                "sources": {int(s): s.name.lower() for s in KeypointSource}}


def hand_poses(keypoints: Sequence[np.ndarray | None], handedness: Sequence[str | None],
               depth_at: Callable[[int], Any] | None, K: np.ndarray, T_world_camera: np.ndarray,
               settings: HandPoseSettings | None = None) -> HandPoses:
    """:class:`HandPoses` of a sequence (module docstring). ``depth_at`` None: RGB only (no 3D, no gripper)."""
    st = settings or HandPoseSettings()
    kps = [None if kp is None else np.asarray(kp, float).reshape(21, 2) for kp in keypoints]
    lifted = lift_sequence(kps, depth_at, K, T_world_camera, st.lift, handedness=list(handedness))
    grippers = [None if p is None else hand_to_gripper(p.world, h, st.gripper)
                for p, h in zip(lifted, handedness, strict=True)]
    return HandPoses(keypoints_px=kps, pose3d=lifted, gripper=grippers)
