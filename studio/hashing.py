"""The one cache-key helper: a short SHA-256 of JSON-serialisable parts.

Every cache (pipeline stages, extraction.json, plans, simulations) keys its entries by exactly the inputs
the result depends on; serialising them as sorted-key JSON makes equal inputs give equal keys across
processes and runs (``default=str`` covers paths and other plain objects).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def cache_key(*parts: Any, length: int = 24) -> str:
    """Hex digest (``length`` characters) of the parts, each serialised as sorted-key JSON."""
    h = hashlib.sha256()
    for p in parts:
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:length]
