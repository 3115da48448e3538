"""The tag stage's pieces: whether a bundle wants tags, the tag settings of a run, the detection and its
result (tags as JSON-ready dicts per frame, the tongs' state when its tags are seen).

Tag sizes (the black square, m) come from the settings or ``meta.json`` (:mod:`studio.perception.tag_sizes`);
a bundle whose meta gives a size for any tag id (``tag_size`` or per-id ``tag_sizes``) wants tags.
"""

from __future__ import annotations

import numpy as np

from studio.io.bundle import Bundle
from studio.settings import PerceptionSettings


def _wants_tags(bundle: Bundle, st: PerceptionSettings) -> bool:
    """Whether the tag stage runs: ``st.tags`` when set, else for a tongs bundle or when any tag has a size
    (:meth:`studio.perception.tag_sizes.TagSizes.resolve`: the settings' ``tag_size`` / ``tag_sizes``, the
    meta's ``tag_size`` or per-id ``tag_sizes``)."""
    from studio.perception.tag_sizes import TagSizes

    if st.tags is not None:
        return st.tags
    return bundle.meta.task == "tongs" or TagSizes.resolve(_tag_settings(st), bundle.meta).any


def _tag_settings(st: PerceptionSettings):
    return st.tongs if st.tag_size is None else st.tongs.model_copy(update={"tag_size": st.tag_size})


def _tag_detections(bundle: Bundle, st: PerceptionSettings, on_frame, on_tags=None,
                    poses: bool = True) -> tuple[list[list], list[str]]:
    """Tags per frame (ROI-tracked AprilTag detection, :class:`TagDetection` lists) and warnings; without
    ``poses`` the tags have no final poses yet (:class:`studio.perception.tongs.TagPoser` gives them)."""
    from studio.perception.tongs import detect_tag_sequence

    return detect_tag_sequence(bundle, _tag_settings(st), on_frame=on_frame, on_tags=on_tags, poses=poses)


def _tags_result(bundle: Bundle, st: PerceptionSettings, detected: tuple[list[list], list[str]]
                 ) -> tuple[list[list[dict]], dict | None, list[str]]:
    """The tag stage's result from :func:`_tag_detections`: tags as dicts, the tongs' state (when its tags
    are seen) and the warnings of both."""
    from studio.perception.tongs import tongs_state

    tags, warn = detected[0], detected[1]
    result = tongs_state(tags, _tag_settings(st), bundle.meta.T_world_camera, bundle.meta.fps)
    warnings = warn + [w for w in result.warnings if w not in warn]
    out = detected[2] if len(detected) > 2 else [_tag_dicts(frame) for frame in tags]
    seen = result.valid.any()
    return out, (result.to_json() if seen else None), warnings


def _tag_dicts(frame: list) -> list[dict]:
    """One frame's tags as :func:`extract` reports them (JSON-ready dicts, rounded)."""
    return [{"id": t.id, "corners": np.round(t.corners, 3).tolist(),
             "T_camera_tag": None if t.T_camera_tag is None else np.round(t.T_camera_tag, 6).tolist(),
             "refined_with_depth": bool(t.refined_with_depth)} for t in frame]


def _detect_tags(bundle: Bundle, st: PerceptionSettings, on_frame) -> tuple[list[list[dict]], dict | None, list[str]]:
    """Tags per frame and the tongs' state when its tags are seen (:func:`_tags_result`)."""
    return _tags_result(bundle, st, _tag_detections(bundle, st, on_frame))
