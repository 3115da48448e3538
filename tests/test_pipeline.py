"""The extraction pipeline end to end on a synthetic demonstration, its cache, edits and the CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from app.cli import main  # noqa: E402
from studio.errors import SettingsError  # noqa: E402
from studio.evaluate import evaluate  # noqa: E402
from studio.io import BundleWriter, open_bundle  # noqa: E402
from studio.pipeline import StageCache, extract  # noqa: E402
from studio.settings import PerceptionSettings, load_settings, parse_settings  # noqa: E402
from studio.synth import generate  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _frame_cache(tmp_frame_cache):
    """Decoded-frame caches of this module's bundles go to a temporary folder."""


@pytest.fixture(scope="module")
def pick(tmp_path_factory) -> Path:
    return generate("pick_place", tmp_path_factory.mktemp("pipe") / "pick", seed=21, frames=120)


def test_extract_finds_the_contact_and_a_close_trajectory(pick: Path):
    b = open_bundle(pick)
    r = extract(b)
    gt = b.ground_truth()
    ev = evaluate(r.to_json(), gt)
    assert ev["windows_found"] == 1 and ev["windows_missed"] == 0
    assert max(abs(e) for e in ev["window_start_errors"] + ev["window_end_errors"]) <= 4
    assert ev["trajectory_rms_m"] < 0.025
    assert ev["hand_box_iou_median"] > 0.6 and ev["object_box_iou_median"] > 0.6
    assert abs(r.table_height - gt["table_height"]) < 0.005
    out = r.to_json()
    assert set(out) >= {"contact_windows", "trajectory", "hand_boxes", "object_boxes", "tags", "warnings"}
    assert len(out["trajectory"]["frames"]) == len(out["trajectory"]["world"]) > 60
    json.dumps(out)   # plain JSON


def test_extract_is_deterministic_and_cached(pick: Path):
    cache = StageCache()
    a = extract(open_bundle(pick), cache=cache).to_json()
    b = extract(open_bundle(pick), cache=StageCache()).to_json()
    for d in (a, b):
        d.pop("timing")
    assert a == b
    # an edit of the contact windows re-uses the detector stages
    cache.hits.clear()
    cache.misses.clear()
    r = extract(open_bundle(pick), annotations={"contact_windows": [[40, 90]]}, cache=cache)
    assert "hands" in cache.hits and "objects" in cache.hits and not cache.misses
    assert r.contact_windows == [[40, 90]] and r.detected_contact_windows == a["contact_windows"]
    assert r.phase[39] == "approach" and r.phase[40] == "contact" and r.phase[91] == "withdraw"


def test_hand_box_override_is_an_input(pick: Path):
    b = open_bundle(pick)
    box = [100.0, 100.0, 160.0, 150.0]
    r = extract(b, annotations={"box_overrides": {"hand": {"30": box}}})
    assert r.hand_boxes[30] == box
    r2 = extract(b)
    assert r2.hand_boxes[30] != box        # the detector's own output is untouched


def test_cache_on_disk_survives_a_new_process(pick: Path, tmp_path: Path):
    extract(open_bundle(pick), cache=StageCache(tmp_path))
    c2 = StageCache(tmp_path)
    extract(open_bundle(pick), cache=c2)
    assert "hands" in c2.hits and "objects" in c2.hits
    (next(tmp_path.glob("hands-*.pkl"))).write_bytes(b"garbage")     # a corrupt cache entry is recomputed
    c3 = StageCache(tmp_path)
    extract(open_bundle(pick), cache=c3)
    assert "hands" in c3.misses


def test_settings_validation(tmp_path: Path):
    with pytest.raises(SettingsError, match="perception.contact.threshold"):
        parse_settings({"perception": {"contact": {"threshold": 5}}})
    with pytest.raises(SettingsError, match="bogus"):
        parse_settings({"perception": {"bogus": 1}})
    p = tmp_path / "s.json"
    p.write_text("{oops")
    with pytest.raises(SettingsError, match="not valid JSON"):
        load_settings(p)
    p.write_text(json.dumps({"perception": {"contact": {"median_window": 9}}}))
    assert load_settings(p).perception.contact.median_window == 9
    assert PerceptionSettings().contact.threshold == 0.3


def test_no_hand_gives_warnings_not_a_crash(tmp_path: Path, pick: Path):
    src = open_bundle(pick)
    w = BundleWriter(tmp_path / "table", src.meta)
    for _ in range(20):
        w.add(src.color(0) * 0 + 120, src.depth_raw(0))
    b = open_bundle(w.close())
    r = extract(b)
    assert r.contact_windows == [] and r.warnings
    assert all(h is None for h in r.hand_boxes)


def test_cli_extract_and_evaluate(pick: Path, tmp_path: Path, capsys):
    out = tmp_path / "r.json"
    assert main(["extract", str(pick), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["contact_windows"]
    capsys.readouterr()
    assert main(["evaluate", str(pick), "--result", str(out), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["windows_found"] >= 1 and metrics["trajectory_rms_m"] < 0.05
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"perception": {"contact": {"threshold": -1}}}))
    assert main(["extract", str(pick), "--settings", str(bad)]) == 2
    assert "threshold" in capsys.readouterr().err


def test_cli_extract_of_a_long_video_uses_the_worker(pick: Path, tmp_path: Path, capsys, monkeypatch):
    """`studio extract` starts the worker process for a long video whose frames are decoded already (for a
    short one its start-up would cost more than it saves); the result is the same either way."""
    import app.cli as cli

    assert open_bundle(pick).write_frame_cache()
    short, long_ = tmp_path / "short.json", tmp_path / "long.json"
    assert main(["extract", str(pick), "--out", str(short)]) == 0
    monkeypatch.setattr(cli, "_WORKER_MIN_FRAMES", 100)
    assert main(["extract", str(pick), "--out", str(long_)]) == 0
    assert "with the worker process" in capsys.readouterr().err
    a, b = json.loads(short.read_text()), json.loads(long_.read_text())
    assert b["timing"]["worker"] == 1.0
    a.pop("timing"), b.pop("timing")
    assert a == b


def test_trajectory_smoothing_has_no_lag_at_window_ends():
    from studio.perception.trajectory import smooth

    t = np.linspace(0, 1, 40)
    pts = np.stack([t, t ** 2, np.zeros_like(t)], axis=1)
    out = smooth(pts, 7, 2)
    assert np.abs(out - pts).max() < 1e-9            # a quadratic passes a 2nd-order filter unchanged
    noisy = pts + np.random.default_rng(0).normal(0, 0.002, pts.shape)
    out = smooth(noisy, 7, 2)
    assert np.abs(out[-1] - pts[-1]).max() < 0.004   # the end is fitted, not lagged
    assert np.abs(out - pts).std() < np.abs(noisy - pts).std()


def test_cli_plan_and_grasps(pick: Path, tmp_path: Path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", str(pick), "--out", str(out)]) == 0
    plan = json.loads(out.read_text())
    assert plan["robot"] == "panda" and len(plan["joint_names"]) == 7
    assert len(plan["times"]) == len(plan["positions"]) == len(plan["gripper"]) == len(plan["ee_poses"])
    assert np.all(np.diff(plan["times"]) > 0) and max(plan["gripper"]) == 1.0
    assert plan["grasp"]["windows"][0]["source"] in ("proposal", "offset")
    assert "valid" in plan["validity"]
    capsys.readouterr()
    assert main(["grasps", str(pick), "--top", "2", "--json"]) == 0
    grasps = json.loads(capsys.readouterr().out)
    assert grasps and len(grasps[0]["candidates"]) <= 2
    assert main(["plan", str(pick), "--robot", "/nonexistent.urdf"]) == 2
    assert "Traceback" not in capsys.readouterr().err


def _plain(r) -> dict:
    out = r.to_json()
    out.pop("timing")
    out["hand_points"] = [None if h is None or h.grasp_point_camera is None else np.asarray(h.grasp_point_camera).tolist()
                          for h in r.hand]
    return out


def test_fast_paths_give_the_same_extraction(pick: Path, tmp_path: Path):
    """The decoded-frame cache, the worker process (tags, and a share of the hands' frames), the tag
    thread and the cached steps after the detectors change nothing: the result equals a sequential run
    that decodes the PNGs itself."""
    from studio.pipeline import start_workers

    assert start_workers(wait=True)
    tongs = generate("tongs", tmp_path / "tongs", seed=3, frames=40)
    for path in (pick, tongs):
        os.environ["STUDIO_FRAME_CACHE"] = "off"
        ref = extract(open_bundle(path), cache=StageCache(), parallel=False)
        os.environ["STUDIO_FRAME_CACHE"] = str(tmp_path / "frames")
        first = open_bundle(path)
        assert not first.frame_cache_open
        fast = extract(first, cache=StageCache(tmp_path / path.name))
        assert first.frame_cache_open
        reopened = open_bundle(path)        # a later session: frames from the cache, stages from disk
        assert reopened.frame_cache_open
        again = extract(reopened, cache=StageCache(tmp_path / path.name))
        recomputed = extract(reopened, cache=StageCache(), preload_frames=False)
        assert _plain(fast) == _plain(ref) == _plain(again) == _plain(recomputed)
        assert fast.timing["cpu_s"] > 0 and fast.timing["fps"] > 0
        assert fast.timing["worker"] == 0.0 and recomputed.timing["worker"] == 1.0   # frames cached: the worker
        assert ref.timing["worker"] == 0.0
        assert ("objects_with_hands_s" in recomputed.timing) == (path == pick)   # the tracker beside the worker
        if path == tongs:
            assert ref.tags is not None and any(ref.tags) and "tags_s" in fast.timing


def test_an_edit_reruns_only_contact_and_trajectory(pick: Path, tmp_path: Path):
    from studio.pipeline import hand_object_gaps

    b = open_bundle(pick)
    extract(b, cache=StageCache(tmp_path))
    cache = StageCache(tmp_path)
    edited = PerceptionSettings.model_validate({"contact": {"threshold": 0.35}})
    r = extract(b, edited, cache=cache, preload_frames=False)
    assert {"hands", "objects", "hand_z", "table"} <= set(cache.hits)
    assert not (set(cache.misses) - {"gaps"})           # only frames of new windows would be measured
    ref = extract(b, edited, cache=StageCache(), preload_frames=False)
    assert _plain(r) == _plain(ref)
    # the gap memo returns what a fresh computation gives
    from studio.perception.trajectory import lift

    pts, _ = lift(ref.hand, b.depth, b.meta.K, b.meta.T_world_camera, PerceptionSettings().trajectory)
    wins = [[0, len(b) - 1]]
    fresh = hand_object_gaps(b, pts, ref.hand_boxes, ref.object_boxes, wins)
    memo: dict[int, float] = {}
    one = hand_object_gaps(b, pts, ref.hand_boxes, ref.object_boxes, wins, memo=memo)
    two = hand_object_gaps(b, pts, ref.hand_boxes, ref.object_boxes, wins, memo=memo)
    assert np.isfinite(fresh).sum() > 20
    assert np.array_equal(fresh, one, equal_nan=True) and np.array_equal(one, two, equal_nan=True)


def test_a_hands_failure_beside_the_object_tracker_is_raised(pick: Path, monkeypatch):
    """With the worker, the object tracker reads hand boxes as they are detected: a failure of the hands
    stage then is raised as it is, not turned into an object-detection warning; the next run is fine."""
    import studio.perception.hands as H
    from studio.pipeline import start_workers

    assert start_workers(wait=True)
    b = open_bundle(pick)
    assert b.write_frame_cache()
    real = H._Builtin.finish

    def broken(self, i, p):
        if i == 0:
            raise ValueError("hands broke")
        return real(self, i, p)
    monkeypatch.setattr(H._Builtin, "finish", broken)
    with pytest.raises(ValueError, match="hands broke"):
        extract(b, cache=StageCache())
    monkeypatch.setattr(H._Builtin, "finish", real)
    r = extract(b, cache=StageCache())
    assert r.timing["worker"] == 1.0 and "objects_with_hands_s" in r.timing and r.contact_windows


def test_streamed_tags_and_their_failures_give_the_same_extraction(tmp_path: Path, monkeypatch):
    """Tongs: the worker streams each frame's tags to the object detector here. When the worker cannot
    write them, or dies during the tags, the stage runs here instead: the same result, no hang."""
    import signal
    import threading

    import studio.pipeline as P

    assert P.start_workers(wait=True)
    before = set(P._stream_root().glob("studio-tags-*"))       # (another process's may be there)
    path = generate("tongs", tmp_path / "tongs", seed=4, frames=60)
    b = open_bundle(path)
    assert b.write_frame_cache()
    ref = extract(b, cache=StageCache(), parallel=False)
    streamed = extract(b, cache=StageCache())
    assert "tags_worker_s" in streamed.timing and streamed.timing["worker"] == 1.0
    assert _plain(streamed) == _plain(ref)
    # the object found by its own tag: the detector reads the streamed tags frame by frame
    by_tag = PerceptionSettings.model_validate({"objects": {"tag_id": 10}})
    ref_tag = extract(b, by_tag, cache=StageCache(), parallel=False)
    read: list[int] = []
    real_getitem = P._TagStream.__getitem__
    monkeypatch.setattr(P._TagStream, "__getitem__", lambda self, k: read.append(k) or real_getitem(self, k))
    streamed_tag = extract(b, by_tag, cache=StageCache())
    monkeypatch.undo()
    assert set(range(len(b))) <= set(read)
    assert "tags_worker_s" in streamed_tag.timing and _plain(streamed_tag) == _plain(ref_tag)
    assert "tag" in set(ref_tag.object_sources) and ref_tag.object_sources != ref.object_sources

    # the stream's folder gone: the worker's task fails at its first file
    real_init = P._TagStream.__init__

    def no_folder(self, *a, **k):
        real_init(self, *a, **k)
        os.rmdir(self.dir)
    monkeypatch.setattr(P._TagStream, "__init__", no_folder)
    lost = extract(b, cache=StageCache())
    assert "tags_worker_s" not in lost.timing and _plain(lost) == _plain(ref)
    monkeypatch.undo()

    # the worker killed while it detects the tags
    pid = P.worker_pids()[0]
    timer = threading.Timer(0.15, lambda: os.kill(pid, signal.SIGKILL))
    timer.start()
    try:
        killed = extract(b, cache=StageCache())
    finally:
        timer.join()
        P.stop_workers()
    assert "tags_worker_s" not in killed.timing and _plain(killed) == _plain(ref)
    assert P.start_workers(wait=True)          # a new worker for what follows
    again = extract(b, cache=StageCache())
    assert "tags_worker_s" in again.timing and _plain(again) == _plain(ref)
    assert not set(P._stream_root().glob("studio-tags-*")) - before
