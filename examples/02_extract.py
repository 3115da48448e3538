"""02 - extract what the demonstration shows: hand and object boxes, contact windows, the 3D trajectory.

``studio.extract`` runs the perception pipeline (the same as ``studio extract`` and the browser studio)
with typed settings (:class:`studio.Settings`: here a stricter contact threshold, set as a partial
settings dictionary), then prints the contact windows (inclusive frame ranges), the grasp-point
trajectory inside the first one (world, metres) and the warnings that say what could not be measured.

    python examples/02_extract.py [BUNDLE]
"""

from __future__ import annotations

import numpy as np

import studio
from _demo import demo_bundle

bundle = studio.open_bundle(demo_bundle())
settings = studio.Settings.model_validate({"perception": {"contact": {"threshold": 0.35}}})
ext = studio.extract(bundle, settings)
print("contact windows (inclusive frames):", ext.contact_windows)
print(f"hand boxes in {sum(b is not None for b in ext.hand_boxes)} of {len(bundle)} frames, "
      f"object boxes in {sum(b is not None for b in ext.object_boxes)}")
if ext.contact_windows:
    s, e = ext.contact_windows[0]
    path = np.asarray(ext.trajectory_world[s:e + 1], float)
    ok = np.all(np.isfinite(path), axis=1)
    print(f"grasp point in window {s}-{e}: from {np.round(path[ok][0], 3)} to {np.round(path[ok][-1], 3)} m "
          f"({ok.sum()} of {len(path)} frames measured)")
for w in ext.warnings:
    print("warning:", w)
print(f"{ext.timing['fps']} frames/s")
