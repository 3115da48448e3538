"""Exports: the plan as CSV / ROS JointTrajectory YAML (pure functions), the REST plan / simulate / export
endpoints on a small synthetic session (FastAPI TestClient), tongs arrays as npz, the simulation video, the
standalone 3D replay in headless Chromium, and ``studio export``."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from studio import exports as E
from studio.planning import PlanSettings

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"


def toy_plan(n: int = 40, robot: str = "panda") -> dict:
    """A plan JSON with uneven sample times, tiny and negative values (number formatting) and a gripper."""
    rng = np.random.default_rng(3)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.05, n - 1)])
    names = [f"panda_joint{i + 1}" for i in range(7)]
    q = np.stack([0.3 * np.sin(t * (i + 1)) - 0.1 * i for i in range(7)], 1)
    q[5, 2] = 1e-5      # written as 0.00001: YAML 1.1 would read "1e-05" as a string
    q[6, 3] = -2.5e-7
    g = np.clip((t - t[n // 2]) * 5, 0, 1)
    return {"version": 1, "robot": robot, "joint_names": names, "times": t.round(5).tolist(),
            "positions": q.round(6).tolist(), "gripper": g.round(4).tolist(), "ee_poses": [],
            "T_world_robot": np.eye(4).tolist(), "validity": {"valid": True, "problems": []}, "skills": [],
            "grasp": None, "warnings": [], "timing": {}}


# -- pure functions --------------------------------------------------------------------------------
def test_csv_parses_back_to_the_plan():
    plan = toy_plan()
    text = E.plan_csv(plan)
    assert text.splitlines()[0] == "time," + ",".join(plan["joint_names"]) + ",gripper"
    names, t, q, g = E.read_plan_csv(text)
    assert names == plan["joint_names"]
    assert np.array_equal(t, plan["times"]) and np.array_equal(q, plan["positions"])   # exact, not close
    assert np.array_equal(g, plan["gripper"])
    import csv
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == len(plan["times"]) and float(rows[5]["panda_joint3"]) == 1e-5


def test_joint_trajectory_yaml_loads_as_a_ros2_joint_trajectory():
    plan = toy_plan()
    d = yaml.safe_load(E.joint_trajectory_yaml(plan, frame_id="world"))
    assert set(d) == {"header", "joint_names", "points"}
    assert d["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "world"}     # ROS 2: no seq
    assert d["joint_names"] == plan["joint_names"]
    assert len(d["points"]) == len(plan["times"])
    times = [p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in d["points"]]
    assert np.all(np.diff(times) > 0)
    assert np.allclose(times, plan["times"], atol=1e-9)
    for p in d["points"]:
        assert isinstance(p["time_from_start"]["sec"], int) and 0 <= p["time_from_start"]["nanosec"] < 10 ** 9
        assert all(isinstance(x, float) for x in p["positions"] + p["velocities"])
        assert p["accelerations"] == [] and p["effort"] == []
    q = np.array([p["positions"] for p in d["points"]])
    assert np.array_equal(q, plan["positions"])
    v = np.array([p["velocities"] for p in d["points"]])
    assert np.all(v[0] == 0) and np.all(v[-1] == 0)
    # the YAML equals the dict form
    assert d == json.loads(json.dumps(E.joint_trajectory(plan)))


def test_ros1_yaml_uses_ros1_field_names():
    d = yaml.safe_load(E.joint_trajectory_yaml(toy_plan(), ros=1))
    assert d["header"] == {"seq": 0, "stamp": {"secs": 0, "nsecs": 0}, "frame_id": "world"}
    assert set(d["points"][3]["time_from_start"]) == {"secs", "nsecs"}
    with pytest.raises(E.ExportError, match="--ros 2"):
        E.joint_trajectory_yaml(toy_plan(), ros=3)


def test_velocities_are_finite_differences():
    t = np.array([0.0, 0.1, 0.3, 0.4, 0.7])
    q = np.stack([2.0 * t, -0.5 * t], 1)      # constant velocity: exact inside, zero at the rest ends
    v = E.joint_velocities(t, q)
    assert np.allclose(v[1:-1], [[2.0, -0.5]] * 3)
    assert np.all(v[[0, -1]] == 0)
    q2 = np.stack([t ** 2], 1)                # uneven central differences of t^2 are exact: 2 t
    assert np.allclose(E.joint_velocities(t, q2)[1:-1, 0], 2 * t[1:-1])


def test_gripper_is_its_own_trajectory_of_the_actuated_joint():
    plan = toy_plan()
    docs = list(yaml.safe_load_all(E.joint_trajectory_yaml(plan, include_gripper=True)))
    assert len(docs) == 2
    arm, grip = docs
    assert arm["joint_names"] == plan["joint_names"]                 # the arm's trajectory has no finger joints
    assert grip["joint_names"] == ["panda_finger_joint1"]            # joint2 mimics joint1 in the URDF: left out
    w = np.array([p["positions"][0] for p in grip["points"]])
    g = np.array(plan["gripper"])
    assert np.isclose(w[g == 0].max(), 0.04) and np.isclose(w[np.argmax(g)], 0.04 * (1 - g.max()))
    assert [p["time_from_start"] for p in grip["points"]] == [p["time_from_start"] for p in arm["points"]]
    assert yaml.safe_load(E.joint_trajectory_yaml(plan))["joint_names"] == plan["joint_names"]


def test_bad_plans_and_formats_are_clear_errors():
    with pytest.raises(E.ExportError, match="not a plan"):
        E.plan_csv({"times": [0.0]})
    bad = toy_plan()
    bad["times"][3] = bad["times"][2]
    with pytest.raises(E.ExportError, match="strictly increasing"):
        E.joint_trajectory_yaml(bad)
    empty = toy_plan()
    empty.update(times=[], positions=[], gripper=[])
    with pytest.raises(E.ExportNotAvailable, match="add a contact window"):
        E.plan_csv(empty)
    with pytest.raises(E.UnknownFormat, match="json, csv, ros, npz, mp4, html, mcap, rosbag2, rrd"):
        E.check_format("pdf")
    assert E.export_filename("demo", "json") == "demo-plan.json"
    assert E.export_filename("../a b/ü", "mcap") == "a_b_-plan.mcap"      # no path, no spaces, no hidden file
    with pytest.raises(E.ExportNotAvailable, match="no tongs"):
        E.tongs_arrays(None)


def test_plan_inputs_from_annotations():
    T = np.eye(4).tolist()
    assert E.user_grasps({"grasp": None}) is None
    assert E.user_grasps({"grasp": {"windows": {"1": T}}}) == {"1": T}           # the Grasp panel's form
    assert E.user_grasps({"grasp": {"0": {"T_world_grasp": T}}}) == {"0": T}
    with pytest.raises(E.ExportError, match="contact window 1 is not a rigid"):
        E.user_grasps({"grasp": {"windows": {"0": [[1, 2]]}}})
    st = E.plan_settings_from_annotations({"robot": "ur5", "grasp": {"base_xy_yaw": [0.1, -0.5, 90], "speed": 0.4}})
    assert st.robot == "ur5" and st.base_xy_yaw == [0.1, -0.5, 90] and st.speed == 0.4
    assert E.plan_settings_from_annotations({"speed": 0.8}).speed == 0.8                 # top level wins
    assert E.plan_settings_from_annotations({}).model_dump() == PlanSettings().model_dump()
    with pytest.raises(E.ExportError, match="speed in \\(0, 1\\]"):
        E.plan_settings_from_annotations({"grasp": {"speed": 3}})


# -- the REST API on a small synthetic session ----------------------------------------------------------
@pytest.fixture(scope="module")
def api(tmp_path_factory, synth_bundle):
    from fastapi.testclient import TestClient

    from app.api import create_app
    from studio.session import SessionStore

    store = SessionStore(tmp_path_factory.mktemp("export") / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    return store, TestClient(create_app(store))


def test_plan_endpoint_caches_by_inputs(api):
    store, client = api
    r = client.post("/api/sessions/pick/plan")
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["robot"] == "panda" and len(plan["times"]) > 10 and plan["joint_names"][0] == "panda_joint1"
    assert set(plan) >= {"version", "positions", "gripper", "ee_poses", "T_world_robot", "validity", "skills",
                         "warnings", "timing"}
    key = r.headers["x-studio-key"]
    assert r.headers["x-studio-cached"] == "0"
    assert (store.cache_dir("pick") / "export" / f"plan-{key}.json").is_file()
    r2 = client.post("/api/sessions/pick/plan")
    assert r2.headers["x-studio-cached"] == "1" and r2.json() == plan
    # the json export is that file, with a download name
    r3 = client.get("/api/sessions/pick/export/json")
    assert r3.status_code == 200 and r3.json() == plan
    assert 'filename="pick-plan.json"' in r3.headers["content-disposition"]
    # csv and ros exports of the same plan
    r4 = client.get("/api/sessions/pick/export/csv")
    assert r4.status_code == 200 and r4.headers["content-type"].startswith("text/csv")
    names, t, q, g = E.read_plan_csv(r4.text)
    assert names == plan["joint_names"] and np.array_equal(q, plan["positions"]) and np.array_equal(t, plan["times"])
    r5 = client.get("/api/sessions/pick/export/ros?gripper=1")
    arm, grip = yaml.safe_load_all(r5.text)
    assert arm["joint_names"] == plan["joint_names"] and grip["joint_names"] == ["panda_finger_joint1"]
    assert "sec" in arm["points"][1]["time_from_start"]                       # ROS 2 by default
    assert "secs" in yaml.safe_load(client.get("/api/sessions/pick/export/ros?ros=1").text)["points"][1][
        "time_from_start"]
    assert 'pick-joint_trajectory.yaml' in r5.headers["content-disposition"]
    # a changed input (the robot) is a new plan
    assert client.patch("/api/sessions/pick/annotations", json={"robot": "ur5"}).status_code == 200
    r6 = client.post("/api/sessions/pick/plan")
    assert r6.status_code == 200 and r6.json()["robot"] == "ur5" and r6.headers["x-studio-key"] != key
    assert r6.headers["x-studio-cached"] == "0"
    client.post("/api/sessions/pick/undo")
    assert client.post("/api/sessions/pick/plan").headers["x-studio-cached"] == "1"


def test_export_errors(api):
    _store, client = api
    r = client.get("/api/sessions/pick/export/pdf")
    assert r.status_code == 404 and "json, csv, ros, npz, mp4, html, mcap, rosbag2, rrd" in r.json()["detail"]
    r = client.get("/api/sessions/nope/export/json")
    assert r.status_code == 404 and "no session" in r.json()["detail"]
    assert client.post("/api/sessions/nope/plan").status_code == 404
    assert client.post("/api/sessions/bad.id/simulate").status_code == 400
    r = client.get("/api/sessions/pick/export/npz")
    assert r.status_code == 409 and "no tongs" in r.json()["detail"]
    assert "html" in client.get("/api/info").json()["export_formats"]
    assert "/export/${fmt}" in client.get("/").text          # the landing page links the downloads


def test_bad_state_is_409(store):
    """A tiny session where perception finds no grasp to follow: the plan holds the robot at home (its JSON
    says it is not valid); motion exports and the simulation refuse, saying what to do."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    client = TestClient(create_app(store))
    plan = client.post("/api/sessions/demo/plan").json()
    assert not plan["validity"]["valid"] and len(plan["times"]) == 1 and plan["skills"] == []
    assert client.get("/api/sessions/demo/export/json").status_code == 200
    for r in (client.get("/api/sessions/demo/export/csv"), client.post("/api/sessions/demo/simulate"),
              client.get("/api/sessions/demo/export/html"), client.get("/api/sessions/demo/export/mcap"),
              client.get("/api/sessions/demo/export/rrd")):
        assert r.status_code == 409 and "add a contact window" in r.json()["detail"]
    # planning / simulation errors about the session's state become 409; other errors keep their class
    with pytest.raises(E.ExportNotAvailable, match="never seen"):
        with E._state_errors():
            raise E.StudioError("the object is never seen without the hand in front of it")
    with pytest.raises(E.UnknownFormat):
        with E._state_errors():
            raise E.UnknownFormat("x")


def test_simulate_and_mp4(api):
    import cv2

    _store, client = api
    r = client.post("/api/sessions/pick/simulate")
    assert r.status_code == 200, r.text
    v = r.json()
    assert isinstance(v["success"], bool) and "reasons" in v and v["sim"]["sim_seconds"] > 0
    assert client.post("/api/sessions/pick/simulate").headers["x-studio-cached"] == "1"
    r = client.get("/api/sessions/pick/export/mp4")
    assert r.status_code == 200 and r.headers["content-type"] == "video/mp4"
    assert 'pick-simulation.mp4' in r.headers["content-disposition"]
    path = ARTIFACTS / "export_simulation.mp4"
    ARTIFACTS.mkdir(exist_ok=True)
    path.write_bytes(r.content)
    from studio.exports.video import probe

    info = probe(path)                    # FFmpeg (PyAV) reads the codec: H.264 in yuv420p, what browsers play
    assert (info.codec, info.pix_fmt) == ("h264", "yuv420p") and info.width % 2 == 0 and info.height % 2 == 0
    cap = cv2.VideoCapture(str(path))
    n, ok, frame = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), *cap.read()
    cap.release()
    duration = client.post("/api/sessions/pick/plan").json()["times"][-1]
    assert ok and frame.shape == (480, 640, 3) and frame.std() > 5
    assert n >= int(duration * 30)        # 30 frames per simulated second, the plan and the hold after it


def test_recording_exports_over_the_api(api, tmp_path):
    """mcap, rosbag2 (a zip of the bag folder) and rrd downloads: named, typed, 0644, read by their own readers."""
    import stat
    import zipfile

    from mcap.reader import make_reader

    store, client = api
    r = client.get("/api/sessions/pick/export/mcap")
    assert r.status_code == 200, r.text
    assert 'pick-plan.mcap' in r.headers["content-disposition"] and r.headers["x-studio-cached"] == "0"
    summary = make_reader(io.BytesIO(r.content)).get_summary()
    assert "/joint_states" in {c.topic for c in summary.channels.values()}
    assert client.get("/api/sessions/pick/export/mcap").headers["x-studio-cached"] == "1"
    cached = sorted((store.cache_dir("pick") / "export").glob("mcap-*.mcap"))
    assert len(cached) == 1 and stat.S_IMODE(cached[0].stat().st_mode) == E.file_mode()
    r = client.get("/api/sessions/pick/export/rosbag2")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    names = zipfile.ZipFile(io.BytesIO(r.content)).namelist()
    assert any(n.endswith("/metadata.yaml") for n in names) and any(n.endswith(".db3") for n in names)
    r = client.get("/api/sessions/pick/export/rrd")
    assert r.status_code == 200 and 'pick-recording.rrd' in r.headers["content-disposition"]
    (tmp_path / "x.rrd").write_bytes(r.content)
    import rerun as rr

    assert len(rr.chunk.RrdReader(tmp_path / "x.rrd").recordings()) == 1


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip("needs Debian's chromium at /usr/bin/chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _drawn(png: bytes) -> float:
    """Fraction of pixels of a screenshot that differ from the page's white background."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    return float(np.mean(np.abs(img - 255).sum(axis=2) > 60))


def test_html_replay_opens_from_file_without_a_server(api, browser, tmp_path):
    import cv2

    _store, client = api
    r = client.get("/api/sessions/pick/export/html")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert 'pick-scene.html' in r.headers["content-disposition"]
    html = r.text
    assert "window.__VISER_EMBED_DATA__=" in html and len(html) > 500_000
    path = tmp_path / "pick-scene.html"
    path.write_text(html)
    page = browser.new_page(viewport={"width": 1000, "height": 700})
    logs: list[str] = []
    requests: list[str] = []
    page.on("console", lambda m: logs.append(m.text))
    page.on("request", lambda q: requests.append(q.url))
    page.goto(path.as_uri())
    end = time.monotonic() + 60
    drawn, first = 0.0, None
    clip = {"x": 250, "y": 100, "width": 500, "height": 450}
    while time.monotonic() < end:
        time.sleep(1.0)
        if any("Embedded data loaded" in m for m in logs):
            first = page.screenshot(clip=clip, timeout=120_000)
            drawn = _drawn(first)
            if drawn > 0.08:      # table, points, paths and robot: measured 0.20 of this view
                break
    moved = 0.0
    if first is not None:         # the replay plays: the robot moves along the plan's timeline
        end = time.monotonic() + 20
        while moved < 0.003 and time.monotonic() < end:
            time.sleep(1.0)
            a = cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_COLOR).astype(int)
            b = cv2.imdecode(np.frombuffer(page.screenshot(clip=clip, timeout=120_000), np.uint8), cv2.IMREAD_COLOR).astype(int)
            moved = float(np.mean(np.abs(a - b).sum(axis=2) > 60))
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "export_scene_html.png"), timeout=120_000)
    page.close()
    assert any("Embedded data loaded" in m for m in logs), logs[:10]
    assert drawn > 0.08, f"the 3D view shows almost nothing ({drawn:.3f} of the pixels drawn)"
    assert moved >= 0.003, f"the replay does not move ({moved:.4f} of the pixels changed)"
    assert all(u.startswith(("file:", "data:", "blob:")) for u in requests), [u for u in requests if "file:" not in u]


# -- tongs ------------------------------------------------------------------------------------------------
def test_npz_on_a_tongs_demo(tmp_path):
    from conftest import synth_bundle_path

    from studio.perception.tongs import state_action_arrays
    from studio.session import SessionStore
    from fastapi.testclient import TestClient

    from app.api import create_app

    store = SessionStore(tmp_path / "sessions")
    store.create_from_bundle_folder("tongs", synth_bundle_path("tongs", 0, 30))
    client = TestClient(create_app(store))
    r = client.get("/api/sessions/tongs/export/npz")
    assert r.status_code == 200, r.text
    assert 'tongs-tongs.npz' in r.headers["content-disposition"]
    z = np.load(io.BytesIO(r.content), allow_pickle=False)
    assert z["states"].shape == (30, 8) and z["actions"].shape == (30, 8) and len(z["times"]) == 30
    assert list(z["state_names"]) == ["x", "y", "z", "qw", "qx", "qy", "qz", "width"]
    assert z["valid"].mean() >= 0.7      # measured 0.8 (the tongs enter and leave the view)
    q = z["states"][z["valid"], 3:7]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    # the same arrays as the tongs result itself gives
    tj = store.extraction("tongs").json["tongs"]
    direct = state_action_arrays(E.tongs_result_from_json(tj))
    assert np.allclose(z["states"], direct["states"], equal_nan=True)
    for k, m in enumerate(tj["T_world_tcp"]):     # positions are the tool-centre point's, world frame (m)
        if m is not None:
            assert np.allclose(z["states"][k, :3], np.asarray(m)[:3, 3], atol=1e-6)


# -- the CLI --------------------------------------------------------------------------------------------
def test_cli_export_from_a_plan(api, synth_bundle, tmp_path, capsys):
    from app.cli import main

    _store, client = api
    plan_path = tmp_path / "plan.json"
    plan_path.write_text(client.get("/api/sessions/pick/export/json").text)
    out = tmp_path / "t.yaml"
    assert main(["export", str(synth_bundle), "--format", "ros", "--plan", str(plan_path), "--out", str(out)]) == 0
    d = yaml.safe_load(out.read_text())
    assert np.array_equal([p["positions"] for p in d["points"]], json.loads(plan_path.read_text())["positions"])
    assert main(["export", str(synth_bundle), "--format", "pdf", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["studio export: unknown export format 'pdf'; choose one of json, csv, ros, npz, mp4, html, mcap, "
                   "rosbag2, rrd"]
