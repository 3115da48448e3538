"""The contact stage's settings (``perception.contact``): the model, the box-overlap rule and its
refinement, and the 3D cues' metric thresholds. Frames are indices of the bundle's frames; metres."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

OverlapMode = Literal["hand", "iou", "min"]
ContactModel = Literal["3d", "boxes"]


class ContactSettings(BaseModel):
    """How contact windows are found. Frames are indices of the bundle's frames."""

    model_config = ConfigDict(extra="forbid")
    model: ContactModel = Field("3d", description="'3d' = contact from the distance between the hand's and the "
                                "object's 3D points, the hand slowing, its aperture and the object moving with it "
                                "(needs depth; without depth it is 'boxes'); 'boxes' = the thesis' box overlap "
                                "(with the refinement below)")
    touch_m: float = Field(0.02, ge=0.002, le=0.2, description="3d: the hand touches the object when one of its 3D "
                           "points is this close (m) to one of the object's surface points (depth noise of a "
                           "RealSense at 1 m is ~5 mm)")
    release_m: float = Field(0.035, ge=0.002, le=0.3, description="3d: once touching, the hand stays in contact "
                             "while its points are within this (m) of the object's (hysteresis over depth noise)")
    near_m: float = Field(0.08, ge=0.0, le=0.5, description="3d: a hand within this (m) of the object that moves "
                          "it with it touches it (the touching surfaces may be hidden from the camera: a hand "
                          "pushing the far side of an object)")
    hand_band_m: float = Field(0.08, ge=0.01, le=0.5, description="3d: the hand's depth blob is its box's pixels "
                               "within this (m) of the hand's depth, in front of the table")
    table_clear_m: float = Field(0.008, ge=0.0, le=0.05, description="3d: points within this (m) of the table "
                                 "plane are the table, not the object or the hand")
    comotion_ratio: float = Field(0.5, ge=0.0, le=2.0, description="3d: the object moves with the hand when its "
                                  "centre moves at least this fraction of the hand's displacement over the hold")
    move_m: float = Field(0.02, ge=0.0, le=0.5, description="3d: the object counts as moved (held or pushed) when "
                          "its centre moves this far (m)")
    lift_m: float = Field(0.02, ge=0.0, le=0.5, description="3d: a moved object whose points rise this far (m) "
                          "above the table was lifted (a grasp); one that stays on it and is not enclosed by a "
                          "closing hand was pushed or slid (reported, no grasp window)")
    sample_px: int = Field(3, ge=1, le=16, description="3d: every this many pixels of the boxes are lifted to 3D")
    overlap: OverlapMode = Field("hand", description="overlap measure: 'hand' = intersection over the hand box's "
                                 "area (default), 'iou' = intersection over union, 'min' = over the smaller box")
    threshold: float = Field(0.3, ge=0.01, le=1.0, description="overlap above which a frame is in contact")
    median_window: int = Field(5, ge=1, le=61, description="rolling-median window in frames (odd; even is rounded up)")
    min_window: int = Field(8, ge=1, le=300, description="windows shorter than this many frames are dropped "
                            "(a grasp lasts longer than a quarter of a second)")
    refine: Literal["none", "hand_shape"] = Field("hand_shape", description="refine window ends with the hand's "
                                                  "closing and opening ('none' = the thesis' rule alone)")
    merge_gap: int = Field(10, ge=0, le=120, description="overlap windows separated by at most this many frames are "
                           "one contact (the overlap dips while the hand turns a lid)")
    max_missing: float = Field(0.3, ge=0.0, le=1.0, description="windows in which the hand is missing in more than "
                               "this fraction of frames are dropped (the boxes overlap by chance)")
    shape_level: float = Field(0.15, ge=0.0, le=1.0, description="fraction of the way from the holding size to "
                               "the open-hand size at which the fingers count as touching")
    search: int = Field(20, ge=0, le=120, description="frames around each end searched by the refinement")
    max_gap_m: float = Field(0.08, ge=0.0, le=2.0, description="a window is kept only if, in some frame, the hand's "
                             "3D point comes this close to the object's visible 3D points (0 = no check)")
    gap_fill: int = Field(8, ge=0, le=120, description="frames without an object box (hidden by the hand) "
                          "bridged when the overlap before and after is above threshold")
    open_level: float = Field(0.5, ge=0.0, le=1.0, description="an enclosing grasp ends when the hand's size "
                              "has gone this fraction of the way from its holding size to its open size")
    enclosing_leave_m: float = Field(0.01, ge=0.0, le=0.1, description="an enclosing grasp ends no earlier than "
                                     "when the hand has moved this far (m, 3D) from its rest point (0 = off)")
    release_ratio: float = Field(0.5, ge=0.1, le=1.0, description="with the refinement: once above threshold, "
                                 "a frame stays in the overlap window while the overlap is above this fraction "
                                 "of the threshold (hysteresis: a hand box larger than a carried toy overlaps "
                                 "it only ~0.3)")
    still_ratio: float = Field(0.15, ge=0.01, le=0.5, description="the hand is still when its 3D speed is below "
                               "this fraction of its fast (90th percentile) speed around the window")
    arrive_m: float = Field(0.018, ge=0.0, le=0.1, description="grasping a part of an object larger than the "
                            "hand (a handle): contact starts when the hand is this close (m, 3D) to where it "
                            "comes to rest on the object")
    leave_m: float = Field(0.025, ge=0.0, le=0.1, description="... and ends when the hand has moved this far "
                           "(m, 3D) from where it rested after moving the object")
    hidden_frames: int = Field(6, ge=0, le=120, description="a hand lost for at least this many frames where it "
                               "was moving the object with it (its box on the object's) is taken to be hidden by "
                               "the part it holds (a lid opened towards the camera): the hold goes on until the "
                               "part comes to rest (0 = off)")
    hidden_release: float = Field(0.29, ge=0.0, le=1.0, description="a hidden hand lets go this fraction of its "
                                  "hold (from contact start to the part coming to rest) after the part rests "
                                  "(its release is not seen)")
    pass_ratio: float = Field(0.3, ge=0.0, le=1.0, description="a window without rest anchors in which the "
                              "hand's 3D speed never drops below this fraction of its fast (90th percentile) speed "
                              "there is the hand passing over the object, dropped (0 = off)")
    part_rest_deg: float = Field(2.0, ge=0.1, le=30.0, description="a hinged part tracked in depth is at rest once "
                                 "its angle stays within this (deg) of its final angle")
