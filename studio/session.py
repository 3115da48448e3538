"""The session store's old import path: everything here lives in :mod:`studio.service` now
(:mod:`studio.service.store`, :mod:`studio.service.ids`, :mod:`studio.service.uploads`); this module
re-exports it so that ``from studio.session import SessionStore`` (and every other name it had) keeps working."""

from __future__ import annotations

from studio.annotations import (BASE_REACH_M, BOX_KINDS, EDITABLE, ROBOTS, AnnotationError, apply_edit,  # noqa: F401
                                check_camera, check_edit, default_annotations, migrate, pipeline_annotations)
from studio.errors import SessionError, StudioError  # noqa: F401
from studio.io.atomic import write_json_atomic  # noqa: F401
from studio.service.ids import (ID_RE, InvalidSessionId, NothingToUndo, SessionExists, SessionNotFound,  # noqa: F401
                                UploadError, UploadTooLarge, VersionConflict, json_safe, validate_id, with_camera)
from studio.service.store import (ANNOTATIONS, BUNDLE, CACHE, COALESCE_S, EXTRACTION, HISTORY,  # noqa: F401
                                  HISTORY_MAX, ExtractionRun, Listener, SessionInfo, SessionStore)
from studio.service.uploads import (RECORDING_SUFFIXES, UploadLimits, _entry_parts, _find_bundle_root,  # noqa: F401
                                    _id_from_filename, safe_unzip)
