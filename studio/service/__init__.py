"""The studio's services: the session store and the one planning / export service of a session.

- :mod:`~studio.service.ids`: session ids, the store's errors, :func:`json_safe`, :func:`with_camera`;
- :mod:`~studio.service.uploads`: upload limits and the safe unzip of an uploaded bundle;
- :mod:`~studio.service.store`: :class:`SessionStore` (one folder per demonstration: the bundle, the user's
  edits and their history, the pipeline cache and the last extraction);
- :mod:`~studio.service.planning`: the plan, simulation and exports of a session, cached by their inputs;
  REST, the page and the CLI plan through it (:func:`plan_request`, :func:`plan_for`);
- :mod:`~studio.service.simulation`: :func:`simulate_for`, the one simulation of a plan (REST, page, CLI).

``studio.session`` (the store's old path) and ``studio.exports.session`` re-export these.
Nothing here imports ``app``.
"""

from studio.service.ids import (InvalidSessionId, NothingToUndo, SessionExists, SessionNotFound, UploadError,
                                UploadTooLarge, VersionConflict, json_safe, validate_id, with_camera)
from studio.service.planning import (CachedResult, ExportFile, PlanRequest, plan_for, plan_request, session_export,
                                     session_plan, session_simulation)
from studio.service.simulation import simulate_for
from studio.service.store import ExtractionRun, SessionInfo, SessionStore
from studio.service.uploads import UploadLimits, safe_unzip

__all__ = ["CachedResult", "ExportFile", "ExtractionRun", "InvalidSessionId", "NothingToUndo", "PlanRequest",
           "SessionExists", "SessionInfo", "SessionNotFound", "SessionStore", "UploadError", "UploadLimits",
           "UploadTooLarge", "VersionConflict", "json_safe", "plan_for", "plan_request", "safe_unzip",
           "session_export", "session_plan", "session_simulation", "simulate_for", "validate_id", "with_camera"]
