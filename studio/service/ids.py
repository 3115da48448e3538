"""Session ids and the store's errors, and two small helpers every session reader uses.

Session ids match ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$``: no dots, slashes or other path escapes.
"""


from __future__ import annotations

import copy
import dataclasses
import math
import re
from typing import Any

import numpy as np

from studio.errors import SessionError

ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")


class InvalidSessionId(SessionError):
    """A session id is not of the form ``^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$``."""


class SessionNotFound(SessionError):
    """No session has this id."""


class SessionExists(SessionError):
    """A session with this id exists already."""


class VersionConflict(SessionError):
    """The annotations changed since the version the edit was based on."""


class NothingToUndo(SessionError):
    """Undo (or redo) was asked for but the history has no such step."""


class UploadError(SessionError):
    """An uploaded archive or recording is malformed or unsafe (nothing was written)."""


class UploadTooLarge(UploadError):
    """An upload, or what it unpacks to, is larger than the limits allow."""


def validate_id(session_id: Any) -> str:
    """Return ``session_id`` if it is a valid id, else raise :class:`InvalidSessionId`."""
    if not isinstance(session_id, str) or not ID_RE.match(session_id):
        raise InvalidSessionId(
            f"invalid session id {session_id!r}: use 1-64 letters, digits, '-' or '_', starting with a letter or digit"
        )
    return session_id


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays turned into lists and numbers, and NaN / inf turned into None."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def with_camera(bundle, camera: dict | None):
    """``bundle`` seen through a camera override: a shallow copy whose ``meta`` is
    ``dataclasses.replace(bundle.meta, K=..., T_world_camera=...)``; the copy shares the frame caches.
    Returns ``bundle`` itself when there is no override."""
    if not camera:
        return bundle
    changes = {}
    if camera.get("K") is not None:
        changes["K"] = np.asarray(camera["K"], dtype=float)
    if camera.get("T_world_camera") is not None:
        changes["T_world_camera"] = np.asarray(camera["T_world_camera"], dtype=float)
    out = copy.copy(bundle)
    out.meta = dataclasses.replace(bundle.meta, **changes)
    return out

