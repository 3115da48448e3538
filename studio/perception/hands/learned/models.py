"""Locating and verifying the learned detector's model files (MediaPipe Hands, Apache-2.0).

``tools/fetch_models.py`` (run by ``make install``) puts ``palm_detection_full.tflite``, the two landmark
models ``hand_landmark_full.tflite`` and ``hand_landmark_lite.tflite`` (``HandSettings.landmark_model``)
and the licence into ``$STUDIO_MODELS_DIR/mediapipe-hands`` (default: the
repository's git-ignored ``models/`` folder); their sha256 are kept in ``model_files.json`` beside this
module. Nothing is downloaded at run time: missing or altered files raise :class:`ModelFilesError` naming
the command that installs them.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from studio.perception.hands.detection import HandResultsError

__all__ = ["ModelFilesError", "HandModelFiles", "models_folder", "find_models", "models_available"]

_SPEC_PATH = Path(__file__).with_name("model_files.json")
_REPO_ROOT = Path(__file__).resolve().parents[4]
_FIX = "run `make install` (or `python tools/fetch_models.py`) to fetch and verify them"


class ModelFilesError(HandResultsError):
    """The learned hand detector's model files are missing or do not match their pinned sha256."""


@dataclass(frozen=True)
class HandModelFiles:
    """Paths of the verified model files."""

    palm: Path          # palm_detection_full.tflite: 192x192 RGB -> 2016 anchors' boxes + 7 keypoints, scores
    landmarks: Path     # hand_landmark_{full,lite}.tflite: 224x224 RGB crop -> 21 landmarks, presence, handedness
    licence: Path


_VARIANTS = ("full", "lite")


def _needed(variant: str | None) -> list[str]:
    """The files the detector with landmark model ``variant`` reads (the other variant's is not needed;
    None: the default of ``HandSettings.landmark_model``)."""
    if variant is None:
        from studio.perception.hands.settings import HandSettings   # noqa: PLC0415

        variant = str(HandSettings.model_fields["landmark_model"].default)
    if variant not in _VARIANTS:
        raise ValueError(f"landmark model variant must be one of {_VARIANTS}, got {variant!r}")
    return ["palm_detection_full.tflite", f"hand_landmark_{variant}.tflite", "LICENSE"]


def _spec() -> dict:
    return json.loads(_SPEC_PATH.read_text())


def models_folder() -> Path:
    """The folder the model files are read from: ``$STUDIO_MODELS_DIR/mediapipe-hands`` or ``<repo>/models/...``."""
    base = os.environ.get("STUDIO_MODELS_DIR", "").strip()
    return (Path(base).expanduser() if base else _REPO_ROOT / "models") / _spec()["folder"]


@lru_cache(maxsize=16)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    """sha256 of a file, remembered per (path, size, mtime): verified once per process and version."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check(folder: Path, variant: str | None) -> list[str]:
    """Problems with the files of ``variant`` in ``folder`` (empty when each is present and verified)."""
    problems = []
    files = _spec()["files"]
    for name in _needed(variant):
        f = files[name]
        p = folder / name
        if not p.is_file():
            problems.append(f"{name} is missing")
            continue
        st = p.stat()
        if _sha256(str(p), st.st_size, st.st_mtime_ns) != f["sha256"]:
            problems.append(f"{name} does not match its pinned sha256 (corrupt or replaced)")
    return problems


def find_models(folder: str | os.PathLike | None = None, variant: str | None = None) -> HandModelFiles:
    """The verified model files in ``folder`` (default :func:`models_folder`) with the ``variant`` ("full" or
    "lite"; default: the settings' default) landmark model; raises :class:`ModelFilesError`."""
    d = Path(folder) if folder is not None else models_folder()
    problems = _check(d, variant)
    if problems:
        raise ModelFilesError(f"learned hand detector: {'; '.join(problems)} in {d}; {_FIX}, or choose "
                              "HandSettings.detector 'builtin'")
    palm, landmarks, licence = _needed(variant)
    return HandModelFiles(d / palm, d / landmarks, d / licence)


def models_available(folder: str | os.PathLike | None = None, variant: str | None = None) -> bool:
    """True when :func:`find_models` would succeed (detector ``"auto"`` then uses the learned detector)."""
    return not _check(Path(folder) if folder is not None else models_folder(), variant)
