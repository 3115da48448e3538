"""The one planning path (:mod:`studio.service.planning`): REST (``session_plan``) and the page
(``app.ui.plan_panel.PlanStages``) plan a session through the same request and call, so the same session
gives the same plan; the cache keys of the session's plan are those of before the service existed."""

from __future__ import annotations

import hashlib
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="module")
def session(tmp_path_factory, synth_bundle):
    from studio.service import SessionStore

    store = SessionStore(tmp_path_factory.mktemp("service") / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    store.patch("pick", {"speed": 0.6, "base_xy_yaw": None})
    return store, "pick"


def _page_plan(store, sid: str, timeout: float = 300.0) -> dict:
    """The page's plan of the session: PlanStages on a minimal controller showing it."""
    from app.ui.plan_panel import PlanStages
    from studio.service import with_camera

    ann = store.annotations(sid)
    extraction = store.extract(sid).extraction
    bundle = with_camera(store.open_bundle(sid), ann.get("camera"))
    controller = SimpleNamespace(session=SimpleNamespace(id=sid, view_bundle=bundle), result=None, stages=[])
    stages = PlanStages(controller)
    try:
        first = stages.plan(extraction, ann, None)
        assert first.get("pending") and first["_key"]
        done = stages.wait_plan(first["_key"], timeout)
        assert done is not None, "the page's plan did not finish"
        return done[0]
    finally:
        stages.close()
        bundle.close()


def _public(plan: dict) -> dict:
    """A plan JSON without its timing, the page's private fields and the extraction's warnings."""
    return {k: v for k, v in plan.items() if not k.startswith("_") and k not in ("timing", "warnings")}


def test_rest_and_the_page_give_the_same_plan(session):
    from app.ui.plan_panel import PLAN_TIMEOUT_S
    from studio.service import plan_request, session_plan
    from studio.service.planning import session_inputs

    store, sid = session
    ann = store.annotations(sid)
    page_request = plan_request(ann, timeout_s=PLAN_TIMEOUT_S)
    assert page_request.settings.speed == 0.6 and page_request.settings.timeout_s == PLAN_TIMEOUT_S
    # REST reads the same request from the annotations (the page only shortens the search limit)
    rest_inputs = session_inputs(store, sid)
    assert rest_inputs.plan_settings == plan_request(ann).settings
    assert rest_inputs.plan_settings.model_copy(update={"timeout_s": PLAN_TIMEOUT_S}) == page_request.settings
    rest = session_plan(store, sid, plan_settings=page_request.settings)
    page = _page_plan(store, sid)
    assert "error" not in page, page.get("error")
    assert len(rest.json["times"]) > 10
    assert _public(page) == _public(rest.json)
    tail = rest.json["warnings"][len(rest.json["warnings"]) - len(page["warnings"]):]
    assert tail == page["warnings"]     # REST puts the extraction's warnings first

    # the user's grasp of window 1 (top-down, 2 cm above the first contact point): both plan from it
    ext = store.extraction(sid).json
    s = ext["contact_windows"][0][0]
    j = next(i for i, k in enumerate(ext["trajectory"]["frames"]) if k >= s)     # the first grasp point of it
    p = np.asarray(ext["trajectory"]["world"][j], float)
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = p + [0.0, 0.0, 0.02]
    store.patch(sid, {"grasp": {"windows": {"0": T.tolist()}}})
    page_request = plan_request(store.annotations(sid), timeout_s=PLAN_TIMEOUT_S)
    assert set(page_request.user_grasps) == {"0"}
    rest = session_plan(store, sid, plan_settings=page_request.settings)
    page = _page_plan(store, sid)
    assert page["grasp"]["windows"][0]["source"] == "user" == rest.json["grasp"]["windows"][0]["source"]
    assert _public(page) == _public(rest.json)


def test_the_session_plan_keys_are_unchanged(session):
    """The export cache's plan key is the SHA-256 of the same parts as before the service (24 hex
    characters): plans cached by earlier versions are found again."""
    from studio.exports.formats import EXPORT_VERSION
    from studio.planning.plan import PLAN_VERSION
    from studio.service.planning import session_inputs

    store, sid = session
    inputs = session_inputs(store, sid)
    h = hashlib.sha256()
    for p in ("plan", EXPORT_VERSION, PLAN_VERSION, inputs.extraction_key, inputs.plan_settings.model_dump(),
              inputs.user_grasps):
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    assert inputs.plan_key == h.hexdigest()[:24]


def test_a_bad_annotation_is_one_message_on_both_paths():
    from studio.errors import StudioError
    from studio.service import plan_request

    with pytest.raises(StudioError, match="speed"):
        plan_request({"speed": 3})
    with pytest.raises(StudioError, match="grasp of contact window 1"):
        plan_request({"grasp": {"windows": {"0": (2 * np.eye(4)).tolist()}}})
