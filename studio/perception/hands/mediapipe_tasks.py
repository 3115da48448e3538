"""Optional adapter: MediaPipe Tasks' HandLandmarker on the user's own ``.task`` model file
(``HandSettings.detector="mediapipe"``); ``mediapipe`` is imported only then; nothing is downloaded."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from studio.perception.hands.detection import HandDetection, HandResultsError, box_from_keypoints
from studio.perception.hands.settings import HandSettings

def _mediapipe_detect(bundle, st: HandSettings, frames: Sequence[int], on_frame) -> list[HandDetection | None]:
    if not st.mediapipe_model:
        raise HandResultsError("detector 'mediapipe' needs HandSettings.mediapipe_model: the path to a "
                               "hand_landmarker.task file (MediaPipe's hand landmarker model, downloaded by you)")
    model = Path(st.mediapipe_model)
    if not model.is_file():
        raise HandResultsError(f"{model}: MediaPipe model file not found; point mediapipe_model to your "
                               "hand_landmarker.task file")
    try:
        import mediapipe as mp   # noqa: PLC0415 - optional dependency, imported only when asked for
        from mediapipe.tasks.python import BaseOptions   # noqa: PLC0415
        from mediapipe.tasks.python import vision   # noqa: PLC0415
    except ImportError:
        raise HandResultsError("detector 'mediapipe' needs the mediapipe package: pip install mediapipe "
                               "(into the studio's .venv), or use detector 'builtin' or 'imported'") from None
    opts = vision.HandLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(model)),
                                        running_mode=vision.RunningMode.VIDEO, num_hands=2)
    W, H = bundle.meta.width, bundle.meta.height
    out: list[HandDetection | None] = []
    with vision.HandLandmarker.create_from_options(opts) as lm:
        last_ts = -1
        for i in frames:
            rgb = np.ascontiguousarray(bundle.color(i))
            ts = max(last_ts + 1, int(round(1000.0 * i / bundle.meta.fps)))
            last_ts = ts
            res = lm.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb), ts)
            best = None
            for k, lms in enumerate(res.hand_landmarks or []):
                kp = np.array([[p.x * W, p.y * H] for p in lms], float)
                cat = res.handedness[k][0] if res.handedness and len(res.handedness) > k and res.handedness[k] else None
                score = float(cat.score) if cat is not None else 1.0
                # MediaPipe labels hands as if the image were mirrored (selfie view): swap for a scene camera
                hd = None
                if cat is not None and cat.category_name:
                    hd = {"left": "right", "right": "left"}.get(cat.category_name.lower())
                box = box_from_keypoints(kp, W, H)
                if box is not None and (best is None or score > best.score):
                    best = HandDetection(box=box, score=score, handedness=hd, keypoints=kp,
                                         detector="mediapipe")
            out.append(best)
            if on_frame is not None:
                on_frame()
    return out


# ------------------------------------------------------------------------------------------------
