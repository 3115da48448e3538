"""Settings of the grasp-point trajectory (:class:`TrajectorySettings`): how the point is chosen, lifted,
checked and smoothed."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class TrajectorySettings(BaseModel):
    """How the grasp point is chosen, lifted and smoothed."""

    model_config = ConfigDict(extra="forbid")
    point: Literal["detector", "box_center", "keypoints"] = Field(
        "detector", description="'detector' = the hand detector's own 3D grasp point when it gives one, "
        "'box_center' = the hand box centre (the thesis), 'keypoints' = between thumb and index tips")
    depth_patch_px: int = Field(4, ge=0, le=50, description="half-size of the depth patch read around the point")
    depth_quantile: float = Field(0.5, ge=0.0, le=1.0, description="quantile of the patch's depths (0.5 = median)")
    neighbour_frames: int = Field(5, ge=0, le=60, description="frames searched either side when depth is missing")
    outlier_m: float = Field(0.05, ge=0.001, le=1.0, description="a point this far from its neighbours' median is a jump and dropped")
    hand_keypoints: bool = Field(True, description="take the grasp point from the hand's 3D keypoints (the "
                                 "hand-pose stage's gripper point) in frames where they are trusted; the detector's "
                                 "point, carried by its offset to them, elsewhere")
    keypoint_min_palm_measured: int = Field(4, ge=3, le=5, description="a palm grasp point is trusted when at least "
                                            "this many of the wrist and the four MCPs were placed by their own depth "
                                            "(the wrist, index MCP and little MCP always)")
    keypoint_min_measured: int = Field(11, ge=1, le=21, description="... and when at least this many of the 21 "
                                       "keypoints agree with their own depth (else the palm or the fingers read a "
                                       "surface that is not the hand)")
    keypoint_agree_m: float = Field(0.02, ge=0.0, le=0.2, description="where the detector's point is within this "
                                    "(m; the palm's thickness) of the trusted keypoints' point, both lie in the palm "
                                    "and the detector's stands (0 = always the keypoints')")
    keypoint_bridge_frames: int = Field(15, ge=0, le=120, description="frames (either side) over which the offset "
                                        "between the keypoints' point and the detector's is carried into frames "
                                        "without trusted keypoints")
    contact_median_frames: int = Field(5, ge=1, le=31, description="running-median length (frames, odd) that "
                                       "smooths the grasp point inside contact windows (1 = the Savitzky-Golay "
                                       "smoothing there too)")
    smoothing_window: int = Field(7, ge=1, le=61, description="Savitzky-Golay window in frames (1 = no smoothing)")
    smoothing_order: int = Field(2, ge=1, le=5, description="Savitzky-Golay polynomial order")
    follow_part: bool = Field(True, description="a hand holding a hinged part (a lid) moves with it: carry the "
                              "grasp point found at the start of contact along the lid's motion measured in depth")
    part_thickness_m: float = Field(0.008, ge=0.0, le=0.05, description="the lid's assumed thickness (m): its two "
                                    "faces' distance, a weak prior of the hinge fit")
    part_min_turn_deg: float = Field(15.0, ge=1.0, le=180.0, description="the lid must turn this much (deg) to be "
                                     "followed")
    part_rest_deg: float = Field(15.0, ge=1.0, le=90.0, description="the grasp point is read from the frames "
                                 "where the lid has turned less than this (deg)")
    part_min_support: float = Field(0.3, ge=0.0, le=1.0, description="lid planes on fewer points than this "
                                    "fraction of the median (seen nearly edge-on) are replaced by interpolation")
    part_max_disagreement_m: float = Field(0.03, ge=0.001, le=0.5, description="the carried grasp point is used "
                                           "when its median distance to the detector's is below this (m) ...")
    part_min_in_box: float = Field(0.9, ge=0.0, le=1.0, description="... or when it projects into the hand's box "
                                   "(widened by 10 %) in at least this fraction of the frames the hand is seen (the "
                                   "detector's 3D point drifts as the hand turns, its box stays on the hand; "
                                   "1 = only the distance)")
