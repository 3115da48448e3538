"""The demonstration bundle: the studio's input contract.

A bundle is a folder::

    meta.json            fps, width, height, K (3x3), depth_scale (m per unit), T_world_camera (4x4),
                         object_prompt, optional task, distortion, tag_size (m), tag_sizes (m per tag id)
    color/000000.png     RGB frames (PNG or JPG), or a single color.mp4
    depth/000000.png     uint16 depth aligned to colour, 0 = no reading
    ground_truth.json    optional (synthetic demonstrations)

``T_world_camera`` maps OpenCV optical-frame camera coordinates (x right, y down, z forward) to the
world frame (z up). Frames load lazily: nothing but the file list is read until a frame is asked for.

Decoded-frame cache: :meth:`Bundle.write_frame_cache` decodes every frame once into two raw arrays
(``<key>.color.npy`` uint8 (N, H, W, 3) RGB and ``<key>.depth.npy`` uint16 (N, H, W)) under
:func:`frame_cache_dir`; :meth:`Bundle.open_frame_cache` maps them (``np.load(mmap_mode="c")``), after which
``color(i)`` / ``depth_raw(i)`` are memory reads instead of PNG decoding. ``<key>`` hashes the bundle's
resolved path, size and every frame file's name, size and mtime, so an edited, added or replaced frame file
makes a new key (the old entry is evicted by the size budget). ``STUDIO_FRAME_CACHE`` = a folder, or
``off``; ``STUDIO_FRAME_CACHE_GB`` = the budget (default 4).

Modules: :mod:`~studio.io.bundle.meta` (meta.json), :mod:`~studio.io.bundle.reading` (:class:`Bundle`),
:mod:`~studio.io.bundle.validation` (:func:`open_bundle`, every problem listed),
:mod:`~studio.io.bundle.frame_cache` (the decoded-frame cache), :mod:`~studio.io.bundle.writing`
(:class:`BundleWriter`).
"""

from studio.io.bundle.frame_cache import (_FILLS, _FILLS_LOCK, FRAME_CACHE_BUDGET_ENV, FRAME_CACHE_ENV,  # noqa: F401
                                          _evict, _FrameFill, fill_frame_cache_background, frame_cache_budget,
                                          frame_cache_dir, stop_frame_fills)
from studio.io.bundle.meta import BundleMeta, _number, _parse_tag_sizes, parse_meta  # noqa: F401
from studio.io.bundle.reading import (_FRAME_RE, _IMREAD_RGB, _SPEC_BUNDLES, IMAGE_EXTS, Bundle,  # noqa: F401
                                      DepthView, _list_frames, bundle_from_spec, bundle_spec)
from studio.io.bundle.validation import _check_image, open_bundle  # noqa: F401
from studio.io.bundle.writing import BundleWriter, _RawFrames  # noqa: F401

__all__ = ["Bundle", "BundleMeta", "BundleWriter", "DepthView", "bundle_from_spec", "bundle_spec",
           "fill_frame_cache_background", "frame_cache_budget", "frame_cache_dir", "open_bundle", "parse_meta",
           "stop_frame_fills"]
