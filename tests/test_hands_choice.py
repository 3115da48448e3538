"""Which hand manipulates when two are seen: a resting (still) hand loses to one that moves, the user's
handedness wins, the built-in blob is dropped when it lies on the hand passed over, and the tracker seeds
a hand the models do not see while they track another one."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from studio.perception.hands.detection import HandDetection
from studio.perception.hands.learned.landmarks import HandRect, Landmarks
from studio.perception.hands.learned.models import find_models, models_available
from studio.perception.hands.learned.run import LearnedRun
from studio.perception.hands.learned.tracker import STILL_MIN_FRAMES, STILL_PALMS, HandChooser, HandTracker, TrackedHand, _kp_box

VIDEO = Path("/work/shared/data/dex-retargeting-hand/human_hand_video.mp4")
needs_models = pytest.mark.skipif(not models_available(), reason="hand models not installed: run `make install`")


def _hand(id_: int, wrist: tuple[float, float], moved_px: float, handedness: str = "right",
          presence: float = 0.9, palm_px: float = 40.0, age: int = 30) -> TrackedHand:
    """A fake tracked hand: wrist at ``wrist``, the middle finger's root ``palm_px`` above it."""
    kp = np.tile(np.asarray(wrist, float), (21, 1))
    kp[9] = kp[0] + [0.0, -palm_px]
    kp[1:9] += np.linspace(-15, 15, 8)[:, None] * [1.0, 0.0] + [0.0, -palm_px / 2]
    kp[10:] += np.linspace(-15, 15, 11)[:, None] * [1.0, 0.0] + [0.0, -1.5 * palm_px]
    lm = Landmarks(kp, np.zeros(21), np.zeros((21, 3)), presence, handedness, 0.9)
    return TrackedHand(id_, lm, HandRect(wrist[0], wrist[1], 80.0, 0.0), "tracked", moved_px, moved_px, age)


def test_still_hand_is_the_one_within_half_a_palm():
    limit = STILL_PALMS * 40.0                  # px, for the fake hands' 40 px palm
    assert _hand(1, (100, 100), moved_px=0.9 * limit).still
    assert not _hand(1, (100, 100), moved_px=1.1 * limit).still
    assert _hand(1, (100, 100), moved_px=1.1 * limit, palm_px=80.0).still      # nearer the camera: a larger palm
    assert not _hand(1, (100, 100), moved_px=0.0, age=STILL_MIN_FRAMES - 1).still    # too new to judge


def test_a_moving_hand_beats_the_resting_one_chosen_first():
    ch = HandChooser()
    idle = _hand(1, (50, 200), 1.0, presence=0.99)
    real = _hand(2, (300, 100), 0.0, presence=0.6)
    assert ch.choose(0, [idle, real]).id == 1               # both still at the start: the surer one
    real = _hand(2, (300, 160), 60.0, presence=0.6)
    assert ch.choose(1, [_hand(1, (50, 200), 2.0, presence=0.99), real]).id == 2
    assert ch.choose(2, [_hand(1, (50, 200), 2.0, presence=0.99), _hand(2, (300, 200), 100.0)]).id == 2
    w = ch.warning()
    assert w is not None and "resting hand" in w and "first at frame 1" in w


def test_handedness_setting_wins_over_motion():
    ch = HandChooser("left")
    idle = _hand(1, (50, 200), 0.0, handedness="left")
    real = _hand(2, (300, 100), 80.0, handedness="right")
    assert ch.choose(0, [idle, real]).id == 1
    assert "the left hand" in (ch.warning() or "")


def _run_stub() -> LearnedRun:
    run = object.__new__(LearnedRun)
    run._prev_box = np.array([280.0, 40.0, 330.0, 110.0])
    run.disagree_frames = run.blob_on_other_frames = run.blob_still_frames = 0
    run._blob_moved = 100.0
    return run


def _det(box) -> HandDetection:
    return HandDetection(box=np.asarray(box, float), score=0.9, detector="builtin")


def test_disagreeing_blob_on_the_passed_over_hand_is_dropped():
    run = _run_stub()
    idle = _hand(1, (50, 200), 1.0)
    real = _hand(2, (300, 100), 80.0)
    learned = _det(_kp_box(real.landmarks.keypoints))
    blob_on_idle = _det(_kp_box(idle.landmarks.keypoints) + [-2, -2, 2, 2])
    assert run._disagree(learned, real, [idle, real], blob_on_idle) is learned
    assert run.blob_on_other_frames == 1
    run._prev_box = blob_on_idle.box
    other = _hand(1, (50, 200), 90.0)                   # a second moving hand: no reason to drop the blob
    assert run._disagree(learned, real, [other, real], blob_on_idle) is blob_on_idle
    seeded = _hand(1, (50, 200), 0.0, age=0)            # nor a track just seeded on the blob (not judged yet)
    assert run._disagree(learned, real, [seeded, real], blob_on_idle) is blob_on_idle


def test_disagreeing_blob_wins_over_a_resting_models_hand():
    run = _run_stub()
    idle = _hand(1, (50, 200), 1.0)
    learned = _det(_kp_box(idle.landmarks.keypoints))
    blob = _det([290.0, 50.0, 330.0, 110.0])             # the moving hand the models do not see
    assert run._disagree(learned, idle, [idle], blob) is blob
    run._prev_box = learned.box                          # even when the models' box continued the last frame's
    assert run._disagree(learned, idle, [idle], blob) is blob


@needs_models
@pytest.mark.skipif(not VIDEO.is_file(), reason=f"{VIDEO} absent (real hand video, see PROVENANCE.md)")
def test_tracker_seeds_a_hand_it_misses_beside_one_it_tracks(monkeypatch):
    """A right hand and its mirror image; the palm detector is made to see only the left half: the seed box
    on the right half (another detector's box) gives a second track though one hand is tracked."""
    import av

    with av.open(str(VIDEO)) as c:
        im = next(f.to_ndarray(format="rgb24") for k, f in enumerate(c.decode(video=0)) if k == 200)
    im = cv2.resize(im, (640, 360), interpolation=cv2.INTER_AREA)
    half = im[:, 160:480]
    frame = np.ascontiguousarray(np.hstack([half, half[:, ::-1]]))
    T = HandTracker(find_models(), max_hands=2)
    palms = T.palms
    monkeypatch.setattr(T, "palms", lambda rgb: [p for p in palms(rgb) if p.box[2] < 320])
    first = T.step(frame)
    assert len(first) == 1 and _kp_box(first[0].landmarks.keypoints)[2] < 330
    right = _kp_box(first[0].landmarks.keypoints)
    mirrored = np.array([640 - right[2], right[1], 640 - right[0], right[3]])
    both = T.step(frame, [mirrored])
    assert len(both) == 2 and {h.source for h in both} == {"tracked", "seed"}
    assert sorted(h.landmarks.handedness for h in both) == ["left", "right"]


def test_a_still_blob_loses_to_the_models_moving_hand():
    """A skin-coloured object the built-in detector boxes, waiting to be pushed: while the models' hand
    moves and the blob has not, the models' hand is kept, though the blob's box continued the last frame's."""
    run = _run_stub()
    real = _hand(2, (300, 100), 80.0)
    learned = _det(_kp_box(real.landmarks.keypoints))
    toy = _det([200.0, 130.0, 270.0, 200.0])
    run._prev_box = toy.box
    run._blob_moved = 0.4 * STILL_PALMS * real.palm_px
    assert run._disagree(learned, real, [real], toy) is learned and run.blob_still_frames == 1
    run._blob_moved = 3.0 * real.palm_px           # once it moves too: the one continuing the last box
    assert run._disagree(learned, real, [real], toy) is toy


def test_blob_motion_is_measured_from_where_it_was_first_seen():
    run = _run_stub()
    run._blob_prev = run._blob_start = None
    for x in (0.0, 2.0, 4.0, 30.0):
        run._follow_blob(_det([100.0 + x, 100.0, 150.0 + x, 150.0]))
    assert run._blob_moved == pytest.approx(30.0)
    run._follow_blob(_det([400.0, 300.0, 420.0, 320.0]))        # no overlap: another blob
    assert run._blob_moved == 0.0
    run._follow_blob(None)
    assert run._blob_start is None


def test_a_new_models_hand_is_not_taken_for_a_moving_one():
    """At a start the manipulating hand rests too (its blob has not moved): a models' hand tracked for a
    few frames only, which has not moved either, does not beat the blob (the start rule: the built-in)."""
    run = _run_stub()
    run._prev_box = None
    young = _hand(1, (50, 200), 2.0, age=3)
    assert not young.still and not young.moving
    blob = _det([0.0, 60.0, 80.0, 110.0])
    run._blob_moved = 0.0
    assert run._disagree(_det(_kp_box(young.landmarks.keypoints)), young, [young], blob) is blob
