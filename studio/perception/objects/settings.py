"""Settings of object detection (:class:`ObjectSettings`). Pixels are full-resolution image pixels, lengths
metres."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class ObjectSettings(BaseModel):
    """Parameters of :func:`detect_objects`. Pixels are full-resolution image pixels, lengths metres."""

    model_config = ConfigDict(extra="forbid")

    detector: Literal["builtin", "imported", "tag"] = Field(
        "builtin", description="builtin: prompt colour + depth clusters + tracking; tag: the object's own "
                               "AprilTag; imported: boxes from imported_path (GroundingDINO, OWL, ...)")
    imported_path: str | None = Field(None, description="JSON or NPZ of imported detections (detector='imported')")
    initial_box: list[float] | None = Field(
        None, min_length=4, max_length=4,
        description="[x0, y0, x1, y1] px of the object on initial_frame, given by the user, then tracked")
    initial_frame: int = Field(0, ge=0, description="frame of initial_box")
    tag_id: int | None = Field(None, ge=0, description="id of the AprilTag the object carries, if any")
    report: Literal["object", "part"] = Field(
        "object", description="object: the whole object incl. lid and handle (the ground truth's box); "
                              "part: the part the prompt names (e.g. the handle)")
    include_parts: bool = Field(True, description="for a prompt with a part word, add the parts of another colour "
                                                    "(a cream handle) found next to the body to the object's box")
    work_scale: int = Field(2, ge=1, le=4, description="the image is reduced by this factor for detection")
    min_probability: float = Field(0.5, ge=0.05, le=0.95, description="colour posterior above which a pixel is the object's")
    table_margin_m: float = Field(0.008, ge=0.0, le=0.05, description="pixels closer than this to the table plane are table, m")
    edge_table_margin_m: float = Field(0.0, ge=0.0, le=0.05,
                                       description="the table margin when refining box edges at full resolution "
                                                   "(small: an object's bottom edge touches the table), m")
    depth_step_m: float = Field(0.012, ge=0.002, le=0.5,
                                description="depth clusters are cut where neighbouring depths differ by more, m")
    roi_full_res_px: int = Field(40000, ge=0, le=10_000_000,
                                 description="while tracking, a gate of up to this many pixels is analysed at full "
                                             "resolution (else at work_scale)")
    max_height_m: float = Field(0.6, ge=0.05, le=3.0, description="pixels higher than this above the table are not the object, m")
    gate_margin: float = Field(0.3, ge=0.05, le=3.0, description="tracking gate: previous box widened by this fraction of its size")
    reacquire_fraction: float = Field(0.35, ge=0.0, le=1.0,
                                      description="a component outside the gate re-acquires the object if this large "
                                                  "relative to the object's usual area")
    sliver_fraction: float = Field(0.002, ge=0.0, le=0.5,
                                   description="inside the gate, blobs down to this fraction of the object's usual "
                                               "area count (visible slivers of a partly hidden object)")
    min_area_px: int = Field(40, ge=1, le=100000, description="smallest object component, full-resolution pixels")
    refine: bool = Field(True, description="refine box edges at full resolution")
    learn_colour: bool = Field(True, description="adapt the colour model to the video from the first confident detection")
    use_depth: bool = Field(True, description="use the depth images (table plane, above-table clusters)")
    exclude_hands: bool = Field(True, description="refuse first detections mostly inside hand_boxes")
    track_lost: bool = Field(True, description="fill frames without a detection by template tracking / interpolation")
    track_colour_in_gaps: bool = Field(True, description="follow the object through gaps with the colour tracker "
                                                         "seeded from the known box before template matching")
    template_threshold: float = Field(0.55, ge=0.0, le=1.0, description="normalised correlation needed to keep tracking a template")
    max_hold_frames: int = Field(10, ge=0, le=10000, description="frames a lost object's box is held after tracking fails")
    max_gap_frames: int = Field(90, ge=0, le=100000, description="longest gap interpolated between two known boxes, frames")
    max_track_frames: int = Field(60, ge=0, le=100000, description="longest run of frames tracked by template matching")
    tracked_score: float = Field(0.3, ge=0.0, le=1.0, description="score of 'tracked' frames (times the match quality)")
    interpolated_score: float = Field(0.2, ge=0.0, le=1.0, description="score of 'interpolated' and held frames")
    keep_masks: bool = Field(False, description="return the object pixels' mask over the box with each detection")
