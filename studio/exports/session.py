"""Session-level exports, cached: their old import path. The service lives in :mod:`studio.service.planning`
(the one planning path of REST, the page and the CLI); this module re-exports it."""

from __future__ import annotations

from studio.service.planning import (CACHE_KEEP, CACHE_SUBDIR, CachedResult, ExportFile, PlanRequest,  # noqa: F401
                                     SessionInputs, _hash, _state_errors, _Work, plan_for, plan_request, session_export,
                                     session_inputs, session_plan, session_simulation)
