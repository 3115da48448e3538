"""Hands: 2D hand detectors (a learned palm + 21-landmark model, the built-in skin/depth heuristic,
imported results, an optional MediaPipe Tasks adapter), one :class:`HandDetection` per frame.

Frames and units
----------------
Pixels are ``[u, v]`` = ``[column, row]``, the centre of the top-left pixel at ``(0, 0)``; boxes are
``[x0, y0, x1, y1]`` with ``x1``/``y1`` exclusive (the ground truth's convention: a one-pixel box at
column 5 is ``[5, y, 6, y + 1]``). ``grasp_point_camera`` is metres in the camera's optical frame (x right,
y down, z forward, ``studio.transforms``); ``T_world_camera @ p`` takes it to the world.

Modules
-------
``settings``   :class:`HandSettings` (part of ``studio.settings``)
``detection``  :class:`HandDetection`, shared helpers (boxes from keypoints, lifting a pixel with depth)
``imported``   :func:`load_hand_results`: results computed elsewhere (format in that module)
``builtin``    the skin-colour + depth heuristic (algorithm and figures in its docstring)
``mediapipe_tasks``  MediaPipe Tasks' HandLandmarker on a user's ``.task`` file (optional)
``detect``     :func:`detect_hands` / :func:`hand_stream`: dispatch on ``HandSettings.detector``
"""

from studio.perception.hands.builtin import (_CHUNK, _GRASP_W, _S, _Builtin, _chroma, _components,  # noqa: F401
                                             _cov0, _fit_skin, _HandPart, _iter_builtin, _mahalanobis2,
                                             _mean0, _median1, _nanmedian0, _Prepared, _prior_mask,
                                             _run_builtin, _SkinModel, _smooth_points, _Table, _worker_init,
                                             _worker_prepare)
from studio.perception.hands.detect import HandStream, _lift_keypoint_or_box, detect_hands, hand_stream  # noqa: F401
from studio.perception.hands.detection import (HandDetection, HandResultsError, _clip_box,  # noqa: F401
                                               _keypoint_grasp_pixel, box_from_keypoints, lift_box_center)
from studio.perception.hands.imported import load_hand_results
from studio.perception.hands.settings import HandSettings

__all__ = ["HandSettings", "HandDetection", "HandResultsError", "HandStream", "detect_hands", "hand_stream",
           "load_hand_results", "box_from_keypoints", "lift_box_center"]
