"""The tongs stage on a bundle (:func:`tongs_from_bundle`): the tag search, then the state."""

from __future__ import annotations

from typing import Callable

from studio.perception.tags import (
    TagDetection,
)
from studio.perception.tongs.result import TongsResult
from studio.perception.tongs.search import DetectionStats, detect_tag_sequence
from studio.perception.tongs.settings import TongsSettings
from studio.perception.tongs.state import tongs_state


def tongs_from_bundle(bundle, settings: TongsSettings | None = None, on_frame: Callable[[], None] | None = None,
                      stats: DetectionStats | None = None) -> tuple[list[list[TagDetection]], TongsResult]:
    """:func:`detect_tag_sequence` then :func:`tongs_state` on a bundle; the result's warnings hold both's."""
    st = settings or TongsSettings()
    tags, warn = detect_tag_sequence(bundle, st, on_frame, stats)
    res = tongs_state(tags, st, bundle.meta.T_world_camera, bundle.meta.fps)
    res.warnings = warn + [w for w in res.warnings if w not in warn]
    return tags, res
