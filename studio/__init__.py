"""The studio: one human RGB-D demonstration in, a checked robot plan out.

The front door (everything a script needs)::

    import studio
    bundle = studio.open_bundle("demo/")
    ext = studio.extract(bundle)                      # or studio.extract(bundle, studio.Settings(...))
    plan = studio.plan(bundle, ext, {"robot": "panda"})
    verdict = studio.simulate(bundle, ext, plan)
    studio.export(plan, "csv", "plan.csv")

Pipeline packages, in the order data flows: ``io`` (bundles, recordings) -> ``synth`` (synthetic
demonstrations with ground truth) -> ``perception`` -> ``pipeline`` (the cached extraction) ->
``planning`` (retargeting, the plan) with ``robot`` and ``grasps`` -> ``sim`` (MuJoCo) -> ``exports``
(files other tools read) -> ``service`` (sessions, the one planning path of the server and the CLI).

Names are imported on first use (``import studio`` loads no numpy, OpenCV or MuJoCo). The front-door
functions live in :mod:`studio.front`; no module shares their names (the plan is made by
:mod:`studio.planning`, simulated by :mod:`studio.sim`, exported by :mod:`studio.exports`).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"
__all__ = ["open_bundle", "Settings", "extract", "plan", "simulate", "export", "StudioError", "__version__"]

_LAZY = {"open_bundle": ("studio.io", "open_bundle"), "Settings": ("studio.settings", "Settings"),
         "StudioError": ("studio.errors", "StudioError"), "extract": ("studio.front", "extract"),
         "plan": ("studio.front", "plan"), "simulate": ("studio.front", "simulate"),
         "export": ("studio.front", "export")}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'studio' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
