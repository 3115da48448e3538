"""Settings of the hand detectors (:class:`HandSettings`, part of ``studio.settings``). Lengths in metres,
areas in square metres, pixels of the full image."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["HandSettings"]


class HandSettings(BaseModel):
    """Parameters of :func:`detect_hands`. Lengths in metres, areas in square metres, pixels of the full image."""

    model_config = ConfigDict(extra="forbid")

    detector: Literal["auto", "learned", "builtin", "imported", "mediapipe"] = Field(
        "auto", description="'auto' (the learned detector when its models are installed, fused with depth and "
                            "the built-in detector; else 'builtin'), 'learned' (MediaPipe Hands' palm + "
                            "21-landmark models, decoded here), 'builtin' (skin colour + depth, no weights), "
                            "'imported' (a results file), 'mediapipe' (a HandLandmarker .task model file you have)")
    # -- learned detector ---------------------------------------------------------------------
    handedness: Literal["any", "left", "right"] = Field(
        "any", description="the hand that manipulates when two are seen ('any': the one that moves most)")
    max_hands: int = Field(2, ge=1, le=4, description="hands tracked at once (the manipulating one is reported)")
    min_palm_score: float = Field(0.5, ge=0.05, le=0.99, description="palm detections below this score are "
                                                                    "ignored (MediaPipe's default 0.5)")
    min_presence: float = Field(0.5, ge=0.05, le=0.99, description="a hand is lost when the landmark model's "
                                                                  "presence score falls below this")
    landmark_model: Literal["full", "lite"] = Field(
        "lite", description="MediaPipe's landmark model variant: 'lite' (half the CPU time of 'full'; its "
                            "landmarks ~2 % of the palm's length from full's on a real hand, docs/hands.md) "
                            "or 'full'; both are installed by `make install`")
    redetect_every: int = Field(10, ge=1, le=1000, description="while hands are tracked, the palm detector "
                                                               "still runs every this many frames (to find "
                                                               "another hand or a better crop)")
    imported_path: str | None = Field(None, description="JSON or NPZ hand results for detector='imported' "
                                                        "(format in the module docstring)")
    mediapipe_model: str | None = Field(None, description="path to a MediaPipe hand_landmarker.task file "
                                                          "for detector='mediapipe'")
    # -- table / depth foreground -----------------------------------------------------------
    plane_frames: int = Field(5, ge=1, le=50, description="depth frames (evenly spaced) the table plane is fitted on")
    min_height_m: float = Field(0.01, ge=0.0, le=0.1, description="a point belongs to the foreground when it is "
                                                                  "this far above the table plane (m)")
    max_height_m: float = Field(0.7, ge=0.05, le=3.0, description="points higher above the table are ignored (m)")
    table_margin_m: float = Field(0.25, ge=0.0, le=2.0, description="foreground must lie over the table's extent "
                                                                   "widened by this much (m); excludes walls")
    # -- skin colour model --------------------------------------------------------------------
    model_frames: int = Field(10, ge=1, le=100, description="frames (evenly spaced) the per-video skin colour "
                                                           "model is learnt on")
    prior_hue_deg: tuple[float, float] = Field((-15.0, 50.0), description="broad skin prior: hue range in degrees "
                                                                          "(negative = magenta side of red)")
    prior_saturation: tuple[float, float] = Field((0.12, 0.68), description="broad skin prior: HSV saturation range")
    min_value: int = Field(35, ge=0, le=255, description="pixels darker than this (HSV value 0..255) are never skin")
    skin_sigma: float = Field(3.5, ge=0.5, le=10.0, description="Mahalanobis gate of the per-video skin Gaussian "
                                                               "in the chroma plane")
    skin_min_sigma: float = Field(0.05, ge=0.0, le=0.5, description="spread added to the learnt skin Gaussian "
                                                                   "(chroma plane: saturation units)")
    # -- blobs and tracking -------------------------------------------------------------------
    min_area_m2: float = Field(0.0012, ge=0.0, le=0.1, description="smallest visible hand (+ forearm) area (m^2)")
    max_area_m2: float = Field(0.15, ge=0.001, le=2.0, description="largest plausible hand + forearm area (m^2)")
    min_blob_px: int = Field(60, ge=1, le=100000, description="components smaller than this (full-image pixels) are noise")
    merge_distance_m: float = Field(0.03, ge=0.0, le=0.3, description="pieces of skin this close to the chosen blob "
                                                                      "(m, image plane) are merged into it")
    track_gate_m: float = Field(0.12, ge=0.01, le=2.0, description="a blob must lie within this distance (m, per "
                                                                  "frame elapsed) of the last detection to be tracked")
    # -- forearm cut --------------------------------------------------------------------------
    hand_length_m: float = Field(0.19, ge=0.05, le=0.4, description="distal length kept when no wrist is found "
                                                                   "(m, for a forearm of forearm_width_m)")
    min_hand_length_m: float = Field(0.10, ge=0.02, le=0.4, description="the wrist is at least this far from the "
                                                                       "distal end (m)")
    max_hand_length_m: float = Field(0.23, ge=0.05, le=0.5, description="the wrist is at most this far from the "
                                                                       "distal end (m)")
    forearm_width_m: float = Field(0.052, ge=0.02, le=0.2, description="typical forearm width (m) when it cannot "
                                                                       "be measured")
    wrist_width_ratio: float = Field(1.25, ge=1.0, le=3.0, description="the hand starts where the blob is this much "
                                                                       "wider than the forearm")
    wrist_run: int = Field(2, ge=1, le=10, description="... for this many consecutive 2-pixel bins (half resolution)")
    # -- grasp point --------------------------------------------------------------------------
    grasp_model: Literal["calibrated", "centroid"] = Field(
        "calibrated", description="'calibrated': the hand centroid plus an offset predicted from the hand's "
                                  "orientation (fitted on synthetic tuning seeds); 'centroid': the centroid "
                                  "moved grasp_ray_offset_m along the viewing ray")
    grasp_ray_offset_m: float = Field(0.02, ge=-0.1, le=0.1, description="for grasp_model='centroid': the offset "
                                                                         "along the viewing ray (m, into the hand)")
    smooth_frames: int = Field(5, ge=1, le=31, description="grasp points are averaged over this many consecutive "
                                                          "frames (odd; 1 = off)")
    reject_static: bool = Field(True, description="with a still camera, ignore skin-coloured things whose depth never "
                                                  "changes (the video's median depth): objects, not hands")
    static_share: float = Field(0.85, ge=0.3, le=1.0, description="a pixel is static background where it shows "
                                                                  "the video's median depth in at least this share "
                                                                  "of the sampled frames (and does now)")
    static_depth_m: float = Field(0.012, ge=0.001, le=0.2, description="a pixel within this of the median depth "
                                                                       "is static (m)")
    keep_masks: bool = Field(True, description="return each frame's full-size hand mask (H*W bytes per frame; "
                                               "turn off for long videos)")


    @field_validator("prior_hue_deg", "prior_saturation")
    @classmethod
    def _check_range(cls, v: tuple[float, float], info) -> tuple[float, float]:
        lo, hi = v
        limits = (-90.0, 90.0) if info.field_name == "prior_hue_deg" else (0.0, 1.0)
        if not (limits[0] <= lo < hi <= limits[1]):
            raise ValueError(f"{info.field_name} must be (low, high) with {limits[0]} <= low < high <= {limits[1]}, "
                             f"got {v}")
        return v

