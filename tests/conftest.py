"""Shared fixtures: small bundles written with :class:`studio.io.BundleWriter`, session stores, and a cached
synthetic demonstration (:func:`synth_bundle`, :func:`synth_store`) for tests that need real perception."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from studio.io import BundleMeta, BundleWriter
from studio.transforms import apply, invert, look_at, project


def make_test_bundle(path: Path, frames: int = 20, width: int = 160, height: int = 120,
                     ground_truth: bool = True) -> Path:
    """A tiny bundle: a camera looking down at a table plane (z = 0), a coloured square moving across.

    Depth is the table plane seen by the camera (mm). ``ground_truth.json`` (synthetic format) has a hand
    box following the square, a fixed object box, a grasp point moving in a line and one contact window.
    """
    f = 0.9 * width
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    T_wc = look_at(np.array([0.0, -0.6, 0.6]), np.array([0.0, 0.0, 0.0]))
    meta = BundleMeta(fps=30.0, width=width, height=height, K=K, depth_scale=0.001, T_world_camera=T_wc,
                      object_prompt="red cube", task="pick_place")
    # depth of the z=0 plane: intersect each pixel ray with the plane
    u, v = np.meshgrid(np.arange(width) + 0.0, np.arange(height) + 0.0)
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    rays_w = rays_c @ R.T
    z = -t[2] / rays_w[..., 2]  # camera-frame z (rays have z_c = 1)
    depth = np.clip(z * 1000, 0, 65535).astype(np.uint16)
    gt = {"task": "pick_place", "seed": 0, "frames": frames, "fps": 30.0, "contact_windows": [[5, 12]],
          "hand_box": [], "object_box": [], "grasp_point_world": [], "T_world_object": [], "lid_angle": [],
          "tags": [], "tongs": None, "table_height": 0.0}
    T_cw = invert(T_wc)
    s = max(4, width // 10)
    with BundleWriter(path, meta) as w:
        for i in range(frames):
            img = np.full((height, width, 3), (200, 200, 190), np.uint8)
            img[::8, :] = (150, 150, 150)
            x0 = int(10 + (width - 20 - s) * i / max(1, frames - 1))
            y0 = height // 2 - s // 2
            img[y0:y0 + s, x0:x0 + s] = (220, 30, 30)
            img[10:10 + s, width - 10 - s:width - 10] = (30, 30, 220)
            w.add(img, depth)
            p_w = np.array([-0.15 + 0.3 * i / max(1, frames - 1), 0.0, 0.05])
            gt["hand_box"].append([x0, y0, x0 + s, y0 + s] if i < frames - 2 else None)
            gt["object_box"].append([width - 10 - s, 10, width - 10, 10 + s])
            gt["grasp_point_world"].append(p_w.tolist())
            T_wo = np.eye(4)
            T_wo[:3, 3] = p_w
            gt["T_world_object"].append(T_wo.tolist())
            gt["lid_angle"].append(None)
            gt["tags"].append([])
            assert project(K, apply(T_cw, p_w)).shape == (2,)
        return w.close(ground_truth=gt if ground_truth else None)


@pytest.fixture(scope="session")
def make_bundle():
    """The :func:`make_test_bundle` function, for tests that need other sizes."""
    return make_test_bundle


@pytest.fixture
def bundle_dir(tmp_path) -> Path:
    """A 20-frame 160x120 bundle with ground truth."""
    return make_test_bundle(tmp_path / "src_bundle")


@pytest.fixture
def store(tmp_path, bundle_dir):
    """A session store with one session ``demo`` made from :func:`bundle_dir`."""
    from studio.session import SessionStore

    s = SessionStore(tmp_path / "sessions")
    s.create_from_bundle_folder("demo", bundle_dir)
    return s


# -- a small synthetic demonstration, rendered once and shared ---------------------------------------
SYNTH_TASK, SYNTH_SEED, SYNTH_FRAMES = "pick_place", 0, 60
CACHE_ROOT = Path(__file__).resolve().parents[1] / "build" / "test-cache"


def _synth_source_hash() -> str:
    import hashlib

    import studio.synth

    h = hashlib.sha256()
    for p in sorted(Path(studio.synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def synth_bundle_path(task: str = SYNTH_TASK, seed: int = SYNTH_SEED, frames: int = SYNTH_FRAMES) -> Path:
    """A synthetic demonstration rendered with :func:`studio.synth.generate` (640x480), cached under
    ``build/test-cache/`` by task, seed, frames and a hash of the generator's source (it is deterministic),
    so a test run renders it only when the generator changed. Treat it as read-only: copy it to edit it."""
    import fcntl
    import shutil

    from studio.io import open_bundle
    from studio.synth import generate

    path = CACHE_ROOT / f"{task}-s{seed}-f{frames}-{_synth_source_hash()}"
    CACHE_ROOT.mkdir(parents=True, exist_ok=True)
    with open(CACHE_ROOT / ".lock", "a+") as lock:  # parallel test runs render it once
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if path.is_dir():
            try:
                open_bundle(path).close()
                return path
            except Exception:
                shutil.rmtree(path, ignore_errors=True)
        tmp = CACHE_ROOT / f".{path.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        generate(task, tmp, seed=seed, frames=frames)
        tmp.rename(path)
    return path


@pytest.fixture(scope="session")
def synth_bundle() -> Path:
    """A 60-frame 640x480 synthetic pick-and-place (seed 0) with ground truth; shared, read-only."""
    return synth_bundle_path()


@pytest.fixture(scope="module")
def planned_demo(synth_bundle):
    """(bundle, extraction, plan JSON) of :func:`synth_bundle`, extracted and planned once per test module."""
    from studio import exports as E
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.planning.plan import plan_extraction

    b = open_bundle(synth_bundle)
    ext = extract(b)
    plan = E.plan_json(plan_extraction(b, ext), ext)
    yield b, ext, plan
    b.close()


@pytest.fixture
def synth_store(tmp_path, synth_bundle):
    """A session store with one session ``pick`` holding a copy of :func:`synth_bundle`."""
    from studio.session import SessionStore

    s = SessionStore(tmp_path / "synth-sessions")
    s.create_from_bundle_folder("pick", synth_bundle)
    return s


@pytest.fixture(scope="module")
def tmp_frame_cache(tmp_path_factory):
    """Decoded-frame caches of a module's bundles go to a temporary folder (``STUDIO_FRAME_CACHE``)."""
    old = os.environ.get("STUDIO_FRAME_CACHE")
    os.environ["STUDIO_FRAME_CACHE"] = str(tmp_path_factory.mktemp("frames"))
    yield
    if old is None:
        os.environ.pop("STUDIO_FRAME_CACHE", None)
    else:
        os.environ["STUDIO_FRAME_CACHE"] = old
