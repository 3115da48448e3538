"""The studio: one human RGB-D demonstration in, a checked robot plan out.

The front door (everything a script needs)::

    import studio
    bundle = studio.open_bundle("demo/")
    ext = studio.extract(bundle)                      # or studio.extract(bundle, studio.Settings(...))
    plan = studio.plan(bundle, ext, {"robot": "panda"})
    verdict = studio.simulate(bundle, ext, plan)
    studio.export(plan, "csv", "plan.csv")

Pipeline packages, in the order data flows: ``io`` (bundles, recordings) -> ``synth`` (synthetic
demonstrations with ground truth) -> perception -> retargeting -> planning -> simulation -> session.

Names are imported on first use (``import studio`` loads no numpy, OpenCV or MuJoCo). ``plan``,
``simulate`` and ``export`` are also the names of modules (:mod:`studio.plan`, ...): whichever way they
are reached, ``studio.plan`` is that module made callable as the front-door function, so
``studio.plan(bundle, ext)`` and ``from studio.plan import PlanSettings`` both work in any import order.
"""

from __future__ import annotations

import importlib
import sys
import types


__version__ = "0.1.0"
__all__ = ["open_bundle", "Settings", "extract", "plan", "simulate", "export", "StudioError", "__version__"]

_LAZY = {"open_bundle": ("studio.io", "open_bundle"), "Settings": ("studio.settings", "Settings"),
         "StudioError": ("studio.errors", "StudioError"), "extract": ("studio.front", "extract")}
_CALLABLE_MODULES = ("plan", "simulate", "export")   # modules of these names act as the front-door function


class _CallableModule(types.ModuleType):
    """A module whose call runs the front-door function of its name (:mod:`studio.front`)."""

    def __call__(self, *args: object, **kwargs: object) -> object:
        from studio import front

        return getattr(front, self.__name__.rsplit(".", 1)[1])(*args, **kwargs)


class _Package(types.ModuleType):
    """The ``studio`` package: every sub-module of a front-door name is made callable when it is bound."""

    def __setattr__(self, name: str, value: object) -> None:
        if name in _CALLABLE_MODULES and type(value) is types.ModuleType:
            value.__class__ = _CallableModule
        super().__setattr__(name, value)


def __getattr__(name: str) -> object:
    if name in _CALLABLE_MODULES:
        return importlib.import_module(f"studio.{name}")   # binds (callable) through _Package.__setattr__
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'studio' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


sys.modules[__name__].__class__ = _Package
