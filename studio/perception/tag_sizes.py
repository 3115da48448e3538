"""AprilTag sizes: which side length (the black square, metres) each tag id is posed with, where the user
gives it, and a check of those sizes against the depth.

A tag's pose from its corners (PnP) scales with the size it is given: a tag given 34 mm that is 53 mm
across comes out at 64 % of its true range. Sizes therefore come from the user, never from a default:

- the command line: ``--tag-size 0.053`` (every id) and ``--tag-size 10=0.034`` (one id), which land in
  the settings (``PerceptionSettings.tag_size`` / ``TongsSettings.tag_size``, ``TongsSettings.tag_sizes``);
  a settings file may also set ``TongsSettings.object_tag_size`` for the object's tags;
- ``meta.json``: ``"tag_sizes": {"10": 0.034}`` per id, ``"tag_size": 0.024`` for every other id.

For one id the first that is set wins: the settings' size of that id, the settings' object-tag size (for
an object tag), the settings' size of every id, ``meta.json``'s size of that id, ``meta.json``'s
``tag_size``. With none the tag has corners but no pose (a warning says how to give one).

:func:`depth_size_warnings` compares, per id, the range at which the depth plane meets the ray through
the tag's centre with the range of its image-only pose: the ratio is the ratio of the true size to the
given one (depth sensors agree with tag poses to a few percent), so more than 10 % off names the tag,
the size it was given, the size the depth suggests and where to set it.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from studio.errors import SettingsError

MAX_SIZE_ERROR = 0.10     # a size whose depth/image range ratio is further than this from 1 is reported
MIN_FRAMES = 3            # frames with a depth range a tag needs before its size is judged


@dataclass(frozen=True)
class TagSizes:
    """The side (m) of each tag id: ``per_id`` first, then ``default``; None = unknown."""

    default: float | None = None
    per_id: Mapping[int, float] = field(default_factory=dict)

    def of(self, tag_id: int) -> float | None:
        """The side (m) tag ``tag_id`` is posed with, or None when no size is known for it."""
        return self.per_id.get(int(tag_id), self.default)

    @property
    def any(self) -> bool:
        """Some tag has a size."""
        return self.default is not None or bool(self.per_id)

    @classmethod
    def resolve(cls, settings: Any, meta: Any, object_ids: Iterable[int] = ()) -> "TagSizes":
        """The sizes of a run from its :class:`studio.perception.tongs.TongsSettings` (``tag_sizes``,
        ``object_tag_size``, ``tag_size``) over ``meta`` (a :class:`studio.io.BundleMeta`: ``tag_sizes``,
        ``tag_size``); ``object_ids``: the object's tag ids (``object_tag_size`` applies to them)."""
        per_id: dict[int, float] = {int(k): float(v) for k, v in (getattr(meta, "tag_sizes", None) or {}).items()}
        default = getattr(meta, "tag_size", None)
        if getattr(settings, "tag_size", None) is not None:     # the user's size of every id beats the file's
            per_id, default = {}, float(settings.tag_size)
        if getattr(settings, "object_tag_size", None) is not None:
            per_id.update({int(i): float(settings.object_tag_size) for i in object_ids})
        per_id.update({int(k): float(v) for k, v in (getattr(settings, "tag_sizes", None) or {}).items()})
        return cls(None if default is None else float(default), per_id)


def parse_tag_size_args(values: Sequence[str] | None) -> tuple[float | None, dict[int, float]]:
    """``--tag-size`` arguments (``"0.053"`` for every id, ``"10=0.034"`` for one) as (size of every id or
    None, {id: size}); a malformed one is a :class:`SettingsError` naming it and the form to use."""
    every: float | None = None
    per_id: dict[int, float] = {}
    for v in values or []:
        key, _, size = str(v).rpartition("=")
        try:
            s = float(size)
            tag_id = int(key) if key else None
        except ValueError:
            s, tag_id = float("nan"), None
        if not (math.isfinite(s) and 0.0 < s <= 1.0) or (key and (tag_id is None or tag_id < 0)):
            raise SettingsError(f"--tag-size {v}: give the tag's black square in metres for every id (--tag-size "
                                "0.053) or for one id (--tag-size 10=0.034)")
        if tag_id is None:
            every = s
        else:
            per_id[tag_id] = s
    return every, per_id


def _range_ratios(tags_per_frame: Sequence[Sequence[Any]]) -> dict[int, list[tuple[float, float]]]:
    """Per id: (depth range / image range, size used) of every frame where both are known."""
    out: dict[int, list[tuple[float, float]]] = {}
    for frame in tags_per_frame:
        for t in frame or []:
            T_img = getattr(t, "T_camera_tag_image", None)
            r_dep = getattr(t, "depth_range_m", float("nan"))
            size = getattr(t, "tag_size", float("nan"))
            if T_img is None or not (math.isfinite(r_dep) and math.isfinite(size)):
                continue
            r_img = math.sqrt(sum(float(x) ** 2 for x in T_img[:3, 3]))
            if r_img > 0:
                out.setdefault(int(t.id), []).append((r_dep / r_img, size))
    return out


def depth_size_warnings(tags_per_frame: Sequence[Sequence[Any]], max_error: float = MAX_SIZE_ERROR,
                        min_frames: int = MIN_FRAMES) -> list[str]:
    """One warning per tag id whose size disagrees with the depth by more than ``max_error`` (median over
    the frames where the depth was measured on it, at least ``min_frames``), naming the tag and the fix.
    Tags are :class:`studio.perception.tags.TagDetection` (``tag_size``, ``depth_range_m``,
    ``T_camera_tag_image``)."""
    out = []
    for tag_id, rows in sorted(_range_ratios(tags_per_frame).items()):
        if len(rows) < min_frames:
            continue
        ratio = statistics.median(r for r, _ in rows)
        size = statistics.median(s for _, s in rows)
        if abs(ratio - 1.0) <= max_error:
            continue
        true = size * ratio
        out.append(f"tag {tag_id}: its size {1000 * size:.1f} mm disagrees with the depth by {100 * (ratio - 1):+.0f} % "
                   f"(median of {len(rows)} frames): it looks {1000 * true:.1f} mm across; set its size with "
                   f"--tag-size {tag_id}={true:.4f} or \"tag_sizes\": {{\"{tag_id}\": {true:.4f}}} in meta.json")
    return out
