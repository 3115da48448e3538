"""A session's annotations: the user's edits, one typed model, the rules of an edit and the migration of
files written by earlier versions.

``annotations.json`` (what :class:`studio.session.SessionStore` stores)::

    {"version": int,                                   bumped by every edit (undo and redo too)
     "contact_windows": [[start, end], ...] | null,    inclusive frames; null = use the detected windows
     "box_overrides": {"hand": {"<frame>": [x0, y0, x1, y1]}, "object": {...}},   pixels
     "camera": null | {"K": 3x3, "T_world_camera": 4x4},  calibration override (meta.json is never rewritten)
     "grasp": null | {"windows": {"<k>": 4x4 T_world_grasp}},   the user's grasp per contact window (0-based k),
                                                        world, metres
     "robot": "panda",
     "base_xy_yaw": null | [x, y, yaw],                  robot base on the table top (m, m, deg); null = default
     "speed": null | s,                                  speed scaling in (0, 1]; null = the default
     "settings": {...}}                                  a partial :class:`studio.settings.Settings`

Three parts, each used by every reader so that the rules live once:

- :func:`migrate` turns any earlier form into the current one (the store runs it on every read and
  rewrites a file it changed once): the robot base and speed that earlier sessions kept inside ``grasp``
  move to the top level, grasps written directly under ``grasp`` (``{"0": 4x4}``) or as
  ``{"T_world_grasp": 4x4}`` move into ``grasp.windows`` as bare 4x4 poses, missing fields get defaults.
- :func:`check_edit` / :func:`apply_edit`: what a PATCH may contain and how it merges (the messages name
  the field and the fix; a bad edit changes nothing).
- :class:`Annotations`: the typed view of (migrated) annotations for readers (:meth:`Annotations.load`);
  its accessors give the plan's inputs (robot, base, speed, the user's grasps).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.errors import SessionError, StudioError

ROBOTS = ("panda", "ur5", "ur3", "ur10")
EDITABLE = ("contact_windows", "box_overrides", "camera", "grasp", "robot", "base_xy_yaw", "speed", "settings")
BASE_REACH_M = 3.0  # a robot base farther than this from the world origin is a typo
BOX_KINDS = ("hand", "object")
_LEGACY_GRASP_FIELDS = ("base_xy_yaw", "speed")   # kept in ``grasp`` by earlier versions of the Plan panel


class AnnotationError(SessionError):
    """An annotation edit is malformed (unknown field, bad contact window, ...)."""


def default_annotations() -> dict[str, Any]:
    """Fresh annotations: no user edits (contact windows null = the detected ones are used)."""
    return {"version": 1, "contact_windows": None, "box_overrides": {}, "camera": None, "grasp": None,
            "robot": "panda", "base_xy_yaw": None, "speed": None, "settings": {}}


# -- migration -------------------------------------------------------------------------------------
def _migrate_grasp(g: dict, out: dict, edit: bool = False) -> dict | None:
    """``grasp`` in its current form (``{"windows": {"<k>": 4x4}, ...}``), moving legacy base / speed into
    ``out`` (top level) when the top level has none (``edit``: an edit's explicit top-level null wins)."""
    g = copy.deepcopy(g)
    for k in _LEGACY_GRASP_FIELDS:
        if k in g:
            v = g.pop(k)
            if out.get(k) is None and not (edit and k in out):
                out[k] = v
    windows = g.get("windows")
    if not isinstance(windows, dict):
        windows = {k: g.pop(k) for k in [k for k in g if str(k).isdigit()]}
        g.pop("windows", None)
    windows = {str(k): (v.get("T_world_grasp") if isinstance(v, dict) else v) for k, v in windows.items()}
    if windows:
        g["windows"] = windows
    else:
        g.pop("windows", None)
    return g or None


def migrate(raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` (annotations of any earlier version) in the current form; a new dict, ``raw`` untouched.
    Idempotent: ``migrate(migrate(a)) == migrate(a)``; current annotations come back equal."""
    out = copy.deepcopy(raw)
    for k, v in default_annotations().items():  # sessions made by older versions lack newer fields
        out.setdefault(k, v)
    if isinstance(out.get("grasp"), dict):
        out["grasp"] = _migrate_grasp(out["grasp"], out)
    elif out.get("grasp") is not None:   # never accepted by an edit, never read: not a grasp
        out["grasp"] = None
    return out


# -- the rules of an edit --------------------------------------------------------------------------
def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_windows(windows: Any, n_frames: int | None) -> list[list[int]] | None:
    """Contact windows ``[[start, end], ...]`` (inclusive frames) sorted, checked; None stays None."""
    if windows is None:
        return None
    if not isinstance(windows, list):
        raise AnnotationError("contact_windows must be a list of [start, end] frame pairs, e.g. [[10, 40]], "
                              "or null to use the detected windows")
    out = []
    for w in windows:
        if not isinstance(w, (list, tuple)) or len(w) != 2 or not all(_is_int(x) for x in w):
            raise AnnotationError(f"contact window {w!r}: must be [start, end] with whole frame numbers")
        s, e = int(w[0]), int(w[1])
        if s < 0 or e < s:
            raise AnnotationError(f"contact window {w!r}: needs 0 <= start <= end (inclusive frame indices)")
        if n_frames is not None and e >= n_frames:
            raise AnnotationError(f"contact window {w!r}: end is past the last frame {n_frames - 1}")
        out.append([s, e])
    out.sort()
    for a, b in zip(out, out[1:], strict=False):
        if b[0] <= a[1]:
            raise AnnotationError(f"contact windows {a} and {b} overlap; merge them or move one")
    return out


def _frame_key(k: Any, n_frames: int | None) -> str:
    f = int(k) if _is_int(k) or (isinstance(k, str) and k.strip().isdigit()) else None
    if f is None or f < 0 or (n_frames is not None and f >= n_frames):
        last = "" if n_frames is None else f" 0..{n_frames - 1}"
        raise AnnotationError(f"box override frame {k!r}: must be a frame number{last}")
    return str(f)


def _check_box(kind: str, key: str, box: Any, size: tuple[int, int] | None) -> list[float]:
    if (not isinstance(box, (list, tuple)) or len(box) != 4
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in box)):
        raise AnnotationError(f"box_overrides.{kind}[{key}]: {box!r} must be [x0, y0, x1, y1] in pixels")
    x0, y0, x1, y1 = (float(v) for v in box)
    if x1 <= x0 or y1 <= y0:
        raise AnnotationError(f"box_overrides.{kind}[{key}]: {box!r} needs x0 < x1 and y0 < y1 (pixels)")
    if size is not None:
        w, h = size
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            raise AnnotationError(f"box_overrides.{kind}[{key}]: {box!r} leaves the {w}x{h} image; "
                                  f"keep 0 <= x <= {w} and 0 <= y <= {h}")
    return [round(x0, 2), round(y0, 2), round(x1, 2), round(y1, 2)]


def check_box_patch(patch: Any, n_frames: int | None, size: tuple[int, int] | None) -> dict:
    """Normalise a ``box_overrides`` merge patch: frame keys as strings, boxes as 4 floats (null deletes).
    ``size``: the image's (width, height) in pixels, or None when unknown."""
    if not isinstance(patch, dict):
        raise AnnotationError('box_overrides must be a JSON object such as {"hand": {"12": [x0, y0, x1, y1]}}')
    out: dict[str, Any] = {}
    for kind, frames in patch.items():
        if kind not in BOX_KINDS:
            raise AnnotationError(f"box_overrides: unknown kind {kind!r}; use 'hand' or 'object'")
        if frames is None:
            out[kind] = None
            continue
        if not isinstance(frames, dict):
            raise AnnotationError(f"box_overrides.{kind} must map frame numbers to [x0, y0, x1, y1] boxes")
        clean: dict[str, Any] = {}
        for k, box in frames.items():
            key = _frame_key(k, n_frames)
            clean[key] = None if box is None else _check_box(kind, key, box, size)
        out[kind] = clean
    return out


def _matrix(v: Any, shape: tuple[int, int]) -> np.ndarray:
    try:
        M = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return np.zeros(0)
    return M if M.shape == shape and np.all(np.isfinite(M)) else np.zeros(0)


def check_camera(camera: Any) -> dict | None:
    """Validate a camera override ``{"K": 3x3, "T_world_camera": 4x4}`` (either key may be left out)."""
    from studio.transforms import is_rigid

    if camera is None:
        return None
    if not isinstance(camera, dict) or set(camera) - {"K", "T_world_camera"}:
        raise AnnotationError('camera must be null or {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], '
                              '"T_world_camera": 4x4} (either key optional)')
    out: dict[str, Any] = {}
    if camera.get("K") is not None:
        K = _matrix(camera["K"], (3, 3))
        if K.size == 0 or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise AnnotationError("camera.K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (pixels)")
        out["K"] = K.tolist()
    if camera.get("T_world_camera") is not None:
        T = _matrix(camera["T_world_camera"], (4, 4))
        if T.size == 0 or not is_rigid(T, tol=1e-3):
            raise AnnotationError("camera.T_world_camera must be a rigid 4x4 transform (camera optical frame -> "
                                  "world, metres)")
        out["T_world_camera"] = T.tolist()
    return out or None


def check_base(v: Any) -> list[float]:
    """A robot base ``[x, y, yaw]`` (m, m, deg about world z) on the table top, checked; yaw wrapped to
    [-180, 180)."""
    try:
        x, y, yaw = (float(c) for c in v)
    except (TypeError, ValueError):
        raise AnnotationError(f"base_xy_yaw must be [x, y, yaw] (m, m, deg), got {v!r}; null puts the robot "
                              "back at its default place") from None
    if not all(np.isfinite([x, y, yaw])):
        raise AnnotationError("base_xy_yaw must be finite numbers [x, y, yaw] (m, m, deg)")
    if np.hypot(x, y) > BASE_REACH_M:
        raise AnnotationError(f"robot base ({x:.2f}, {y:.2f}) m is {np.hypot(x, y):.1f} m from the world origin "
                              f"(> {BASE_REACH_M:.0f} m): give metres, near the table")
    return [x, y, float((yaw + 180.0) % 360.0 - 180.0)]


def check_speed(v: Any) -> float:
    """A speed scaling in (0, 1], checked."""
    try:
        s = float(v)
    except (TypeError, ValueError):
        raise AnnotationError(f"speed must be a number in (0, 1], got {v!r}") from None
    if not (np.isfinite(s) and 0.0 < s <= 1.0):
        raise AnnotationError(f"speed must be in (0, 1] (a fraction of the robot's joint speed limits), got {s}")
    return s


def check_edit(fields: Any, n_frames: int | None = None, size: tuple[int, int] | None = None) -> dict[str, Any]:
    """The checked, normalised form of an edit ``fields`` (top-level annotation fields) of a session with
    ``n_frames`` frames of ``size`` (width, height) pixels (None = unknown); raises :class:`AnnotationError`."""
    if not isinstance(fields, dict):
        raise AnnotationError("an annotation edit must be a JSON object such as {\"contact_windows\": [[10, 40]]}")
    unknown = sorted(set(fields) - set(EDITABLE))
    if unknown:
        raise AnnotationError(f"unknown annotation field(s) {', '.join(unknown)}; editable: {', '.join(EDITABLE)}")
    clean = dict(fields)
    if "contact_windows" in clean:
        clean["contact_windows"] = check_windows(clean["contact_windows"], n_frames)
    if "robot" in clean and clean["robot"] not in ROBOTS:
        raise AnnotationError(f"robot {clean['robot']!r} is not known; choose one of {', '.join(ROBOTS)}")
    if "settings" in clean and not isinstance(clean["settings"], dict):
        raise AnnotationError("settings must be a JSON object (a partial settings file), e.g. "
                              '{"perception": {"contact": {"threshold": 0.4}}}')
    if "box_overrides" in clean:
        clean["box_overrides"] = check_box_patch(clean["box_overrides"], n_frames, size)
    if "camera" in clean:
        clean["camera"] = check_camera(clean["camera"])
    if "grasp" in clean and clean["grasp"] is not None:
        if not isinstance(clean["grasp"], dict):
            raise AnnotationError("grasp must be a JSON object or null")
        clean["grasp"] = _migrate_grasp(clean["grasp"], clean, edit=True)   # a legacy base / speed inside: top level
    if clean.get("base_xy_yaw") is not None:
        clean["base_xy_yaw"] = check_base(clean["base_xy_yaw"])
    if clean.get("speed") is not None:
        clean["speed"] = check_speed(clean["speed"])
    return clean


def merge_patch(target: Any, patch: Any) -> Any:
    """RFC 7386 JSON merge patch: objects merge recursively, ``null`` deletes a key, anything else replaces."""
    if not isinstance(patch, dict):
        return copy.deepcopy(patch)
    out = dict(target) if isinstance(target, dict) else {}
    for k, v in patch.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = merge_patch(out.get(k), v)
    return out


def apply_edit(ann: dict[str, Any], clean: dict[str, Any]) -> dict[str, Any]:
    """``ann`` with the checked edit ``clean`` applied (a new dict; ``version`` untouched): top-level fields
    are replaced, ``settings`` and ``box_overrides`` merged (RFC 7386); ``settings`` must stay a valid
    partial :class:`studio.settings.Settings`."""
    from studio.settings import parse_settings

    new = copy.deepcopy(ann)
    for k, v in clean.items():
        if k in ("settings", "box_overrides"):
            new[k] = merge_patch(new.get(k, {}), v)
        else:
            new[k] = copy.deepcopy(v)
    if "box_overrides" in clean:
        new["box_overrides"] = {k: v for k, v in new["box_overrides"].items() if v}
    if "settings" in clean:
        try:
            parse_settings(new["settings"])
        except StudioError as e:
            raise AnnotationError(str(e)) from None
    return new


# -- the typed view ----------------------------------------------------------------------------------
class GraspAnnotation(BaseModel):
    """``annotations["grasp"]``: the user's grasp per contact window. Poses are checked by the planner's
    readers (a rigid 4x4, world metres), which name the window in their message."""

    model_config = ConfigDict(extra="allow")
    windows: dict[str, Any] = Field(default_factory=dict, description="'<window index>' -> 4x4 T_world_grasp")


class Annotations(BaseModel):
    """A session's annotations (see the module docstring for each field's frames and units)."""

    model_config = ConfigDict(extra="allow")
    version: int = 1
    contact_windows: list[list[int]] | None = None
    box_overrides: dict[str, dict[str, list[float]]] = Field(default_factory=dict)
    camera: dict[str, Any] | None = None
    grasp: GraspAnnotation | None = None
    robot: str | None = "panda"   # None = panda
    base_xy_yaw: Any = None        # [x m, y m, yaw deg] or None; checked by check_base
    speed: Any = None              # (0, 1] or None; checked by check_speed
    settings: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def load(cls, raw: dict[str, Any] | None) -> "Annotations":
        """The typed view of annotations of any version (:func:`migrate` first). Values were checked when
        they were edited (:func:`check_edit`); the readers of the robot base, speed and grasp poses check
        them again in the terms of their own fix (a Plan panel button, a PATCH)."""
        from pydantic import ValidationError

        try:
            return cls.model_validate(migrate(raw or {}))
        except ValidationError as e:
            what = "; ".join(f"{'.'.join(str(x) for x in er['loc'])}: {er['msg']}" for er in e.errors())
            raise AnnotationError(f"the annotations are malformed ({what}); undo the last edit or fix "
                                  "annotations.json") from None

    @property
    def user_grasps(self) -> dict[str, Any]:
        """The user's grasp per contact window, ``{str(window index): 4x4 T_world_grasp}`` (unchecked)."""
        return {} if self.grasp is None else {k: v for k, v in self.grasp.windows.items() if str(k).isdigit()}

    def pipeline_inputs(self) -> dict[str, Any]:
        """The part that :func:`studio.pipeline.extract` reads."""
        return {"contact_windows": self.contact_windows, "box_overrides": self.box_overrides or {}}


def box_override_frames(ann: dict | None) -> tuple[dict[int, Any], dict[int, Any]]:
    """The user's box overrides of (pipeline) annotations per frame, ``(hand, object)``, each
    ``{frame: [x0, y0, x1, y1]}`` (pixels): the JSON's string frame keys become ints, the boxes stay as
    given (stage cache keys hash them). The one reader of ``box_overrides`` for :func:`studio.pipeline.extract`."""
    over = (ann or {}).get("box_overrides", {}) or {}
    return ({int(k): v for k, v in over.get("hand", {}).items()},
            {int(k): v for k, v in over.get("object", {}).items()})


def pipeline_annotations(ann: dict) -> dict:
    """The part of the (raw) annotations that :func:`studio.pipeline.extract` reads."""
    return {"contact_windows": ann.get("contact_windows"), "box_overrides": ann.get("box_overrides") or {}}
