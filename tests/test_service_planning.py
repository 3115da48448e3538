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


# -- one simulation path: REST, the page and the CLI on one session ----------------------------------------
def _close(a, b, path: str = "verdict") -> None:
    """``a`` and ``b`` (JSON-like) equal, numbers to 1e-6 (the REST plan is read back from its rounded JSON)."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert set(a) == set(b), f"{path}: keys {sorted(set(a) ^ set(b))} differ"
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        assert len(a) == len(b), f"{path}: {len(a)} vs {len(b)} items"
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        assert abs(float(a) - float(b)) <= 1e-6 * max(1.0, abs(float(a))), f"{path}: {a} vs {b}"
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


def _verdict(v: dict) -> dict:
    """A verdict without its run's timings (``sim``) and the page's private fields."""
    return json.loads(json.dumps({k: x for k, x in v.items() if not k.startswith("_") and k != "sim"}))


@pytest.fixture(scope="module")
def fresh(tmp_path_factory, synth_bundle):
    """A session nobody edited: its plan settings are ``studio plan``'s defaults, so the CLI plans it alike."""
    from studio.service import SessionStore

    store = SessionStore(tmp_path_factory.mktemp("service-sim") / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    return store, "pick"


def _page_simulation(store, sid: str, timeout: float = 300.0) -> tuple[dict, dict]:
    """The page's plan and simulation of the session (PlanStages on a minimal controller showing it)."""
    import time

    from app.ui.plan_panel import PlanStages
    from studio.service import with_camera

    ann = store.annotations(sid)
    extraction = store.extract(sid).extraction
    bundle = with_camera(store.open_bundle(sid), ann.get("camera"))
    controller = SimpleNamespace(session=SimpleNamespace(id=sid, view_bundle=bundle), result=None, stages=[])
    stages = PlanStages(controller)
    try:
        key = stages.plan(extraction, ann, None)["_key"]
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            done = stages.wait_plan(key, 1.0)
            if done is not None and not done[1].get("pending"):
                return done
        raise AssertionError("the page's simulation did not finish")
    finally:
        stages.close()
        bundle.close()


def test_rest_the_page_and_the_cli_simulate_alike(fresh, tmp_path, capsys):
    """One session through the three front doors: the same plan validity and the same MuJoCo verdict (the
    page's shorter search limit given to REST and the CLI too)."""
    from app.cli import main
    from app.ui.plan_panel import PLAN_TIMEOUT_S
    from studio.planning.plan import PlanSettings
    from studio.service import plan_request, session_simulation

    store, sid = fresh
    settings = plan_request(store.annotations(sid), timeout_s=PLAN_TIMEOUT_S).settings
    assert settings == PlanSettings(timeout_s=PLAN_TIMEOUT_S)       # an unedited session: the CLI's defaults
    rest = session_simulation(store, sid, plan_settings=settings).json
    plan, page = _page_simulation(store, sid)
    assert "error" not in page, page.get("error")
    assert page["_playback"]["t"], "the page keeps MuJoCo's record to play"
    f = tmp_path / "plan-settings.json"
    f.write_text(json.dumps({"timeout_s": PLAN_TIMEOUT_S}))
    capsys.readouterr()
    assert main(["simulate", str(store.bundle_path(sid)), "--json", "--plan-settings", str(f)]) == 0
    cli = json.loads(capsys.readouterr().out)
    assert rest["plan_valid"] == page["plan_valid"] == cli["plan_valid"] == plan["validity"]["valid"]
    _close(_verdict(rest), _verdict(page))
    _close(_verdict(cli), _verdict(page))
    assert isinstance(page["success"], bool) and page["reasons"] == rest["reasons"] == cli["reasons"]
