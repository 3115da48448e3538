"""01 - open a demonstration bundle and read its frames.

Shows the bundle contract (``meta.json``, colour and depth frames; README, "Demonstration bundle"): the
camera's intrinsics ``K`` (pixels) and pose ``T_world_camera`` (camera optical frame -> world, metres),
one frame's colour (uint8 RGB) and depth (float32 metres, NaN = no reading), and how a malformed bundle
is reported (a :class:`studio.StudioError` naming every problem and its fix).

    python examples/01_open_bundle.py [BUNDLE]
"""

from __future__ import annotations

import numpy as np

import studio
from _demo import demo_bundle

bundle = studio.open_bundle(demo_bundle())
meta = bundle.meta
print(f"{len(bundle)} frames at {meta.fps} fps, {meta.width}x{meta.height} px, task {meta.task!r}, "
      f"object {meta.object_prompt!r}")
print("K (pixels):\n", np.round(meta.K, 1))
print("camera position in the world (m):", np.round(meta.T_world_camera[:3, 3], 3))
k = len(bundle) // 2
rgb, depth = bundle.color(k), bundle.depth(k)
print(f"frame {k}: colour {rgb.shape} {rgb.dtype}; depth {depth.shape} {depth.dtype}, "
      f"{np.isfinite(depth).mean():.0%} valid, median {np.nanmedian(depth):.2f} m")
try:
    studio.open_bundle("no/such/bundle")
except studio.StudioError as e:                       # every defect, each with its fix, on one line
    print("a bad bundle says:", e)
