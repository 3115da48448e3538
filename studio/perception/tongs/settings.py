"""Settings of the tongs stage (:class:`TongsSettings`): the tongs' geometry (tag layout, TCP offset), tag
search, state filtering and event detection."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class TongsSettings(BaseModel):
    """Tag ids, tongs layout and the thresholds of :func:`detect_tag_sequence` and :func:`tongs_state`.

    Lengths in metres, frames are bundle frame indices. The layout defaults are the synthetic tongs of
    ``studio.synth.tasks`` (DeepClaw 2.0's arrangement).
    """

    model_config = ConfigDict(extra="forbid")
    # tag ids
    left_end: int = Field(0, ge=0, description="tag near the end of the left arm (+y of the tongs frame)")
    left_fingers: list[int] = Field([1, 2], min_length=1, max_length=2,
                                    description="tags on the left soft finger, from the hinge outwards")
    right_end: int = Field(3, ge=0, description="tag near the end of the right arm")
    right_fingers: list[int] = Field([4, 5], min_length=1, max_length=2,
                                     description="tags on the right finger, facing left_fingers in order")
    object_tags: list[int] = Field([10], description="tags on the manipulated object")
    tag_size: float | None = Field(None, gt=0.0, le=1.0,
                                   description="every tag's black square (m; --tag-size 0.053); None = meta.json's "
                                   "tag_sizes / tag_size")
    tag_sizes: dict[int, Annotated[float, Field(gt=0.0, le=1.0)]] = Field(
        default_factory=dict, description="black square (m) per tag id (--tag-size 10=0.034); beats tag_size")
    object_tag_size: float | None = Field(None, gt=0.0, le=1.0,
                                          description="object tags' black square (m); None = their id's size as "
                                          "any other tag's (tag_sizes, tag_size, meta.json)")
    # layout
    tcp_offset: list[float] = Field([0.0526, 0.0, -0.0091], min_length=3, max_length=3,
                                    description="TCP from the end tags' midpoint, tongs frame (m; module docstring)")
    finger_half_width: float = Field(0.0165, ge=0.0, le=0.1,
                                     description="from a finger tag's centre to the finger's gripping face (m)")
    arm_half_width: float = Field(0.0165, ge=0.0, le=0.1,
                                  description="from a closed arm's inner edge (through the hinge) to its tags' "
                                  "centres (m)")
    end_tag_x: float = Field(0.202, gt=0.0, le=2.0, description="hinge to the end tags' centres along the arm (m)")
    finger_tag_x: list[float] = Field([0.2365, 0.2695], min_length=1, max_length=2,
                                      description="hinge to the finger tags' centres along the arm (m), per pair")
    pad_x: float = Field(0.253, gt=0.0, le=2.0, description="hinge to the finger pads' centre along the arm (m)")
    max_normal_spread_deg: float = Field(15.0, gt=0.0, le=90.0,
                                         description="tongs tags whose normal is further than this from the one most "
                                         "share are left out (a flipped or bad pose)")
    # detection
    detector: Literal["apriltag", "opencv"] = Field("apriltag", description="tag detector back-end (tags.py)")
    refine_depth: bool = Field(True, description="place tags on the depth image (fast ViSP-style refinement)")
    roi_tracking: bool = Field(True, description="detect in crops around the predicted tags; the whole frame every "
                               "full_frame_every frames and when a tag is lost (module docstring)")
    full_frame_every: int = Field(15, ge=1, le=1000, description="frames between whole-frame searches")
    rescue_opencv: bool = Field(True, description="tags the AprilTag library loses are searched again near their "
                                "predicted place with OpenCV's detector, which finds tags whose white margin is "
                                "partly hidden (coarser corners); OpenCV also takes part in the scouting")
    scout_every: int = Field(2, ge=0, le=1000, description="frames between half-resolution whole-frame searches while "
                             "an object tag (or every tongs tag) is not tracked (0 = never)")
    scout_max_every: int = Field(8, ge=1, le=1000, description="each search that finds nothing doubles the frames "
                                 "to the next, up to this many (a tag lost behind the tongs stays where it was, "
                                 "and its crops look there every frame)")
    roi_margin_px: float = Field(8.0, ge=2.0, le=200.0, description="least margin around a predicted tag (px)")
    roi_margin_side: float = Field(0.4, ge=0.1, le=5.0, description="margin around a predicted tag as a fraction of "
                                   "its side (the larger of this and roi_margin_px, plus half its image speed)")
    lost_track_frames: int = Field(90, ge=0, le=10000, description="frames a lost tag keeps its crops")
    read_threads: int = Field(2, ge=1, le=16, description="threads decoding frames ahead")
    # state
    max_gap_frames: int = Field(5, ge=0, le=120, description="longest run of frames without a TCP that is interpolated")
    smoothing_window: int = Field(5, ge=1, le=61,
                                  description="mean filter (DeepClaw) on states before differentiating (frames)")
    close_margin_m: float = Field(0.0035, ge=0.0, le=0.05,
                                  description="a width this close to the grasp plateau is closed (m)")
    hysteresis_m: float = Field(0.001, ge=0.0, le=0.05,
                                description="extra opening beyond close_margin_m for an open event (m)")
    min_stroke_m: float = Field(0.01, ge=0.0, le=0.5, description="least open-minus-closed width for events (m)")
    event_gap_frames: int = Field(30, ge=0, le=1000,
                                  description="frames of unknown width inside a closed stretch that do not split it")
    min_closed_frames: int = Field(3, ge=1, le=300, description="shorter closed stretches are no grasp")
    object_margin_m: float = Field(0.03, ge=0.0, le=0.5,
                                   description="the object's tag may lie this far outside the fingers' box (m)")
    start_distance_m: float = Field(0.02, gt=0.0, le=1.0, description="TCP travel that ends the initial phase (m)")
    start_speed_m_s: float = Field(0.02, gt=0.0, le=5.0,
                                   description="TCP speed below which the tongs are at rest (m/s)")
    leave_distance_m: float = Field(0.05, gt=0.0, le=2.0,
                                    description="TCP travel from the release that ends placing (m)")

    @model_validator(mode="after")
    def _check_layout(self) -> "TongsSettings":
        if not len(self.left_fingers) == len(self.right_fingers) == len(self.finger_tag_x):
            raise ValueError("left_fingers, right_fingers and finger_tag_x must have the same length (facing pairs)")
        ids = [self.left_end, self.right_end, *self.left_fingers, *self.right_fingers]
        if len(set(ids)) != len(ids) or set(ids) & set(self.object_tags):
            raise ValueError(f"tag ids must be distinct: tongs {ids}, object {self.object_tags}")
        return self
