"""Entry points: :func:`detect_hands` and :func:`hand_stream` dispatch on ``HandSettings.detector``."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from studio.perception.hands.builtin.detector import _Builtin
from studio.perception.hands.builtin.stream import _iter_builtin, _smooth_points
from studio.perception.hands.detection import HandDetection, HandResultsError, _keypoint_grasp_pixel, lift_box_center
from studio.perception.hands.imported import load_hand_results
from studio.perception.hands.mediapipe_tasks import _mediapipe_detect
from studio.perception.hands.settings import HandSettings

__all__ = ["HandStream", "detect_hands", "hand_stream"]



NO_DEPTH_WARNING = ("hands: the bundle has no depth, so hands get boxes and keypoints but no 3D grasp point, 3D "
                    "keypoints or gripper pose (record depth aligned to colour for a 3D trajectory)")


def _lift_keypoint_or_box(bundle, dets: list[HandDetection | None], frames: Sequence[int]) -> None:
    """Grasp points of imported / MediaPipe results: keypoints' finger roots (else box centre) lifted with depth."""
    if not bundle.has_depth:
        return
    K = np.asarray(bundle.meta.K, float)
    for d, i in zip(dets, frames, strict=True):
        if d is None or d.grasp_point_camera is not None:
            continue
        uv = _keypoint_grasp_pixel(d.keypoints) if d.keypoints is not None else None
        d.grasp_point_camera = lift_box_center(bundle.depth(i), K, d.box, uv)


class HandStream:
    """:func:`detect_hands` frame by frame (:func:`hand_stream`): ``get(j)`` is the detection of the j-th
    requested frame, detecting up to it first (its box is final; its grasp point is smoothed over
    neighbouring frames only by :meth:`finish`); :meth:`finish` detects the rest and returns what
    :func:`detect_hands` returns. :meth:`close` abandons the run (the worker's queued work is cancelled)."""

    def __init__(self, dets: list, it, frames: list[int], finish_fn):
        self._dets, self._it, self.frames, self._finish_fn = dets, it, frames, finish_fn
        self._result: tuple | None = None

    def get(self, j: int) -> HandDetection | None:
        while len(self._dets) <= j:
            if self._it is None:
                raise IndexError(j)
            try:
                self._dets.append(next(self._it))
            except StopIteration:
                self._it = None
        return self._dets[j]

    def finish(self) -> tuple[list[HandDetection | None], list[str]]:
        if self._result is None:
            if self._it is not None:
                self._dets.extend(self._it)
                self._it = None
            self._result = self._finish_fn(self._dets)
        return self._result

    def close(self) -> None:
        if self._it is not None:
            self._it.close()
            self._it = None




def detect_hands(bundle, settings: HandSettings | None = None, frames: Sequence[int] | None = None,
                 on_frame: Callable[[], None] | None = None,
                 workers=None) -> tuple[list[HandDetection | None], list[str]]:
    """Hands in ``frames`` (default: all) of ``bundle``: one entry per requested frame (None = no hand), and warnings.

    Boxes and masks are pixels of the full image; ``grasp_point_camera`` is metres in the camera frame.
    ``on_frame()`` is called after each frame. ``workers``: a worker-process executor
    (:func:`studio.pipeline.worker_pool`) that shares the built-in detector's per-frame work when the
    bundle's decoded-frame cache is open (the same result, faster on two cores). Raises
    :class:`HandResultsError` for unusable imported results or MediaPipe model; never for a video without
    a hand (that is a warning).
    """
    return hand_stream(bundle, settings, frames, on_frame, workers).finish()


def hand_stream(bundle, settings: HandSettings | None = None, frames: Sequence[int] | None = None,
                on_frame: Callable[[], None] | None = None, workers=None) -> HandStream:
    """:func:`detect_hands` as a :class:`HandStream`: the built-in and learned detectors' frames are
    detected when asked for (their set-up runs now); imported and MediaPipe results are read at once. Same
    arguments, errors and results."""
    st = settings or HandSettings()
    n = len(bundle)
    frames = list(range(n)) if frames is None else [int(f) for f in frames]
    for f in frames:
        if not 0 <= f < n:
            raise IndexError(f"frame {f} is outside 0..{n - 1}")
    warnings: list[str] = []

    def done(dets: list) -> tuple[list[HandDetection | None], list[str]]:
        if frames and all(d is None for d in dets):
            warnings.append(f"hands: no hand found in any of the {len(frames)} frames; check that a bare hand is "
                            "in view (or import hand results)")
        return dets, warnings

    if not frames:
        return HandStream([], None, frames, lambda dets: (dets, warnings))
    if st.detector in ("imported", "mediapipe"):
        dets = _read_results(bundle, st, frames, on_frame)
        _lift_keypoint_or_box(bundle, dets, frames)
        return HandStream(dets, None, frames, done)
    run = _learned_run(bundle, st, warnings) if st.detector in ("auto", "learned") else None
    if run is not None and (st.detector == "learned" or not bundle.has_depth):
        def done_learned(dets: list) -> tuple[list[HandDetection | None], list[str]]:
            _lift_keypoint_or_box(bundle, dets, frames)
            warnings.extend(run.finish_warnings(len(frames)))
            return done(dets)

        from studio.perception.hands.learned.run import iter_learned

        return HandStream([], iter_learned(run, frames, on_frame), frames, done_learned)
    det = _Builtin(bundle, st, frames)
    det.setup()
    it = _iter_builtin(det, frames, on_frame, workers)

    def done_builtin(dets: list) -> tuple[list[HandDetection | None], list[str]]:
        if run is not None:
            _lift_keypoint_or_box(bundle, dets, frames)      # the learned detections; built-in ones have theirs
            warnings.extend(run.finish_warnings(len(frames)))
        _smooth_points(dets, frames, st.smooth_frames)
        warnings.extend(det.warnings)
        return done(dets)

    if run is not None:
        from studio.perception.hands.learned.run import iter_auto

        it = iter_auto(run, frames, it)
    return HandStream([], it, frames, done_builtin)


def _read_results(bundle, st: HandSettings, frames: list[int], on_frame) -> list[HandDetection | None]:
    """Detections of the 'imported' (a results file) and 'mediapipe' (MediaPipe Tasks) detectors."""
    if st.detector == "mediapipe":
        return _mediapipe_detect(bundle, st, frames, on_frame)
    if not st.imported_path:
        raise HandResultsError("detector 'imported' needs HandSettings.imported_path: a .json or .npz file of "
                               "hand results (format in studio/perception/hands/imported.py)")
    allr = load_hand_results(st.imported_path, len(bundle), bundle.meta.width, bundle.meta.height)
    if on_frame is not None:
        for _ in frames:
            on_frame()
    return [allr[f] for f in frames]


def _learned_run(bundle, st: HandSettings, warnings: list[str]):
    """The learned detector's :class:`~studio.perception.hands.learned.run.LearnedRun`, or None for 'auto'
    when its models are missing (a warning says what to run); 'learned' raises ModelFilesError then."""
    from studio.perception.hands.learned.models import ModelFilesError
    from studio.perception.hands.learned.run import LearnedRun

    try:
        run = LearnedRun(bundle, st)
    except ModelFilesError as e:
        if st.detector == "learned":
            raise
        warnings.append(f"hands: {e}; using the built-in detector meanwhile")
        return None
    if not bundle.has_depth:
        warnings.append(NO_DEPTH_WARNING)
    return run
