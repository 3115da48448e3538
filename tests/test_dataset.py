"""Datasets: scanning, the batch on local Ray (bad input, caching, corrections), phases, statistics, report,
generalisation (DTW/GMM/GMR) and the LeRobot export."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CACHE_ROOT, _synth_source_hash
from studio.dataset.folder import DatasetError, scan_dataset

ROOT = Path(__file__).resolve().parents[1]


def small_demo(task: str, seed: int) -> Path:
    """A 40-frame 320x240 synthetic demo, rendered once per generator version (read-only)."""
    import fcntl

    from studio.dataset.synthetic import render_demo

    CACHE_ROOT.mkdir(parents=True, exist_ok=True)
    with open(CACHE_ROOT / ".lock", "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        return render_demo(CACHE_ROOT / f"small-{task}-s{seed}-{_synth_source_hash()}", task, seed)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """pick_place seeds 0 and 1, box_open seed 0, a broken bundle, a demo without contact, and a session
    (a copy of pick_place seed 0) whose annotations are the user's corrections."""
    root = tmp_path_factory.mktemp("ds") / "dataset"
    root.mkdir()
    for name, task, seed in (("pick-0", "pick_place", 0), ("pick-1", "pick_place", 1), ("box-0", "box_open", 0)):
        shutil.copytree(small_demo(task, seed), root / name)
    broken = root / "broken"
    (broken / "color").mkdir(parents=True)
    shutil.copy(root / "pick-0" / "meta.json", broken / "meta.json")
    (broken / "color" / "000000.png").write_bytes(b"not a png")
    nc = root / "nocontact"
    for sub in ("color", "depth"):
        (nc / sub).mkdir(parents=True)
        for k in range(8):       # the hand still at rest: it never reaches the object
            shutil.copy(root / "pick-0" / sub / f"{k:06d}.png", nc / sub / f"{k:06d}.png")
    shutil.copy(root / "pick-0" / "meta.json", nc / "meta.json")
    sess = root / "sess-0"
    shutil.copytree(root / "pick-0", sess / "bundle")
    (sess / "annotations.json").write_text(json.dumps({"version": 0}))
    (root / "notes.txt").write_text("not a demo")
    return root


def test_scan_finds_kinds_tasks_and_problems(dataset, tmp_path):
    ds = scan_dataset(dataset)
    kinds = {d.id: d.kind for d in ds.demos}
    assert kinds == {"box-0": "bundle", "broken": "bundle", "nocontact": "bundle", "pick-0": "bundle",
                     "pick-1": "bundle", "sess-0": "session"}
    assert ds.tasks()["box_open"] == ["box-0"]
    assert any("mixes tasks" in w for w in ds.warnings)
    with pytest.raises(DatasetError, match="mixes tasks.*--task"):
        ds.select(None)
    assert [d.id for d in ds.select("box_open")] == ["box-0"]
    with pytest.raises(DatasetError, match="no demo has task 'tongs'"):
        ds.select("tongs")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="holds no demonstration.*studio synth"):
        scan_dataset(tmp_path / "empty")
    (tmp_path / "nometa" / "color").mkdir(parents=True)
    ds2 = scan_dataset(tmp_path)
    assert ds2.demos[0].problem and "without meta.json" in ds2.demos[0].problem


def _studio(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, env={**__import__("os").environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl"})


def test_empty_folder_is_one_line_and_a_summary(tmp_path):
    (tmp_path / "empty").mkdir()
    r = _studio("batch", tmp_path / "empty", "--out", tmp_path / "out")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "holds no demonstration" in r.stderr
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["demos"] == [] and "holds no demonstration" in s["warnings"][0]


@pytest.fixture(scope="module")
def batch(dataset, tmp_path_factory):
    from studio.dataset.runner import run_batch

    out = tmp_path_factory.mktemp("batch") / "out"
    res = run_batch(dataset, out, workers=2)
    return out, res


@pytest.mark.slow
def test_batch_reports_every_demo_and_its_problem(batch):
    out, res = batch
    rows = {d["id"]: d for d in res.summary["demos"]}
    assert sorted(rows) == ["box-0", "broken", "nocontact", "pick-0", "pick-1", "sess-0"]
    assert rows["broken"]["ok"] is False and "000000.png" in rows["broken"]["error"]
    assert "replace or re-export" in rows["broken"]["error"]
    nc = rows["nocontact"]
    assert nc["ok"] and nc["contact_windows"] == [] and nc["flags"] == ["no_contact"]
    assert any("draw one on the timeline" in w for w in nc["warnings"])
    for i in ("pick-0", "pick-1", "box-0", "sess-0"):
        assert rows[i]["ok"] and rows[i]["contact_windows"] and rows[i]["plan_valid"] is not None, rows[i]
        assert isinstance(rows[i]["success"], bool)
        for f in ("extraction.json", "plan.json", "verdict.json", "row.json"):
            assert (out / "demos" / i / f).exists()
    assert rows["pick-0"]["contact_windows"] == rows["sess-0"]["contact_windows"]   # the same bundle
    assert res.summary["tasks"] == {"box_open": ["box-0"], "pick_place": ["broken", "nocontact", "pick-0",
                                                                          "pick-1", "sess-0"]}
    assert any("mixes tasks" in w for w in res.summary["warnings"])
    csv = (out / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("id,task,kind,ok") and len(csv) == 7
    run = json.loads((out / "run.json").read_text())
    assert run["jobs"] == 5 and run["demos"]["pick-0"]["rss_mb"] > 50


@pytest.mark.slow
def test_rerun_skips_finished_demos_and_a_correction_reruns_its_demo(batch, dataset):
    from studio.dataset.runner import run_batch

    out, first = batch
    before = (out / "summary.json").read_bytes()
    again = run_batch(dataset, out, workers=1)
    assert again.run["jobs"] == 0 and (out / "summary.json").read_bytes() == before
    # the user corrects the session in the studio: its contact window is set by hand
    ann = dataset / "sess-0" / "annotations.json"
    old = ann.read_text()
    try:
        ann.write_text(json.dumps({"version": 1, "contact_windows": [[15, 27]]}))
        third = run_batch(dataset, out, workers=1)
        assert third.run["jobs"] == 1
        rows = {d["id"]: d for d in third.summary["demos"]}
        assert rows["sess-0"]["contact_windows"] == [[15, 27]]
        assert rows["pick-0"] == {d["id"]: d for d in first.summary["demos"]}["pick-0"]
    finally:
        ann.write_text(old)
    # an interrupted batch: a demo whose job never finished (no row.json) is the only one run again
    (out / "demos" / "pick-1" / "row.json").unlink()
    fourth = run_batch(dataset, out, workers=1)
    assert fourth.run["jobs"] == 2       # pick-1, and sess-0 back to its old annotations


@pytest.mark.slow
def test_report_and_stats(batch):
    from studio.dataset.report import write_report

    out, _ = batch
    page = write_report(out).read_text()
    assert page.count("<svg") >= 12 and "pick_place: 4 demo(s)" in page and "box_open: 1 demo(s)" in page
    assert "<script" not in page and not re.search(r"(src|href)=[\"']?https?:", page)   # opens from disk
    stats = json.loads((out / "stats.json").read_text())
    ph = stats["pick_place"]["phases"]
    assert ph["initial"]["demos"] == 4 and ph["manipulation"]["demos"] == 3 and ph["manipulation"]["duration_s"] > 0.2
    # the mean filter lowers the acceleration peaks (noise differentiated twice) in every phase it has data for
    for name, a in ph.items():
        if a["demos"]:
            assert a["peak_accel_filtered"] <= a["peak_accel"] + 1e-9, name


def test_phases_match_the_synthetic_ground_truth():
    from studio.dataset.phases import PHASES, phase_labels, split_phases

    gt = json.loads((small_demo("pick_place", 0) / "ground_truth.json").read_text())
    path = np.array(gt["grasp_point_world"], float)
    ph = split_phases(path, gt["contact_windows"])
    assert list(ph) == list(PHASES)
    s, e = gt["contact_windows"][0]
    assert ph["manipulation"][0] == s and ph["placing"][1] == e and ph["target"][0] == e + 1
    rest_end = max(k for k, p in enumerate(gt["phase"]) if p == "rest")
    assert abs(ph["initial"][1] - rest_end) <= 3          # the hand starts moving where the truth says
    labels = phase_labels(ph, len(path))
    assert labels[0] == "initial" and labels[-1] == "target" and labels.count("placing") >= 1
    carry = [k for k, p in enumerate(gt["phase"]) if p == "carry"]
    assert labels[carry[len(carry) // 3]] == "manipulation"
    assert split_phases(path, [])["initial"] == (0, len(path) - 1)


def test_mean_filter_keeps_nan_rows_and_averages():
    from studio.dataset.phases import mean_filter

    x = np.arange(10, dtype=float)[:, None].repeat(3, 1)
    x[4] = np.nan
    y = mean_filter(x, 3)
    assert np.isnan(y[4]).all() and y[1, 0] == pytest.approx(1.0) and y[5, 0] == pytest.approx(5.5)


def test_gmr_mean_within_a_centimetre_of_the_noise_free_path():
    from studio.dataset.synthetic import gmr_error

    r = gmr_error(n=5, noise_m=0.005, seed=11)     # tuning used seeds 0-2
    assert r["rms_m"] < 0.01 and r["rms_m"] < r["raw_rms_m"]
    assert 2 <= r["n_components"] <= 12
    assert r["n_components"] == min(r["bic"], key=r["bic"].get)


def test_generalize_flags_a_demo_far_from_the_others_and_aligns_by_phases():
    from studio.dataset.generalize import DemoPath, GeneralizeSettings, dtw_times, generalize
    from studio.dataset.synthetic import synthetic_demos

    demos, _ = synthetic_demos(5, 0.003, seed=4)
    far = demos[2]
    demos[2] = DemoPath(far.id, far.path + np.array([0.0, 0.15, 0.0]), far.windows, far.fps)
    m = generalize(demos, GeneralizeSettings(max_components=6))
    assert m.outliers == [far.id] and m.reference != far.id
    assert m.mean.shape == (len(m.times), 3) and m.cov.shape == (len(m.times), 3, 3)
    assert np.all(np.linalg.eigvalsh(m.cov) > 0)
    js = m.to_json()
    assert js["n_components"] == len(js["gaussians"]) and js["outliers"] == [far.id]
    t = dtw_times(demos[0].path, demos[1].path, 30.0)
    assert np.all(np.diff(t) >= -1e-9)             # a warping path never goes back in time
    p = generalize(demos[:2] + demos[3:], GeneralizeSettings(align="phases", max_components=6))
    assert p.align == "phases" and p.outliers == []
    with pytest.raises(Exception, match="at least two"):
        generalize(demos[:1])


@pytest.mark.slow
def test_generalize_cli_plans_the_mean(batch, dataset, tmp_path):
    out, _ = batch
    r = _studio("generalize", dataset, "--task", "pick_place", "--out", tmp_path / "model.json", "--work", out)
    assert r.returncode == 0, r.stderr
    assert "BIC chose" in r.stdout and "the GMR mean planned" in r.stdout
    assert "left out broken" in r.stderr and "left out nocontact" in r.stderr
    m = json.loads((tmp_path / "model.json").read_text())
    assert m["demos"] == ["pick-0", "pick-1", "sess-0"] and len(m["mean"]) == len(m["times"])
    assert m["robot"]["plan_valid"] is not None and (out / "model" / "plan.json").exists()
    r = _studio("generalize", dataset, "--out", tmp_path / "m2.json", "--work", out, "--no-plan")
    assert r.returncode == 2 and "mixes tasks" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_lerobot_export(batch, dataset, tmp_path):
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    out, res = batch
    lr = tmp_path / "lerobot"
    r = _studio("export-dataset", dataset, "--format", "lerobot", "--out", lr, "--work", out, "--task", "pick_place")
    assert r.returncode == 0, r.stderr
    info = json.loads((lr / "meta" / "info.json").read_text())
    planned = [d for d in res.summary["demos"] if d["task"] == "pick_place" and d["plan_valid"] is not None]
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == len(planned) == 3
    t = pq.read_table(lr / "data" / "chunk-000" / "file-000.parquet")
    for k in ("observation.state", "action"):
        ty = t.schema.field(k).type
        assert ty.value_type == pa.float32() and ty.list_size == 8      # 7 Panda joints + gripper
    for k in ("frame_index", "episode_index", "index", "task_index"):
        assert t.schema.field(k).type == pa.int64()
    assert t.schema.field("timestamp").type == pa.float32()
    assert t.num_rows == info["total_frames"] and t.column("index").to_pylist() == list(range(t.num_rows))
    st = np.array(t.column("observation.state").to_pylist())
    ac = np.array(t.column("action").to_pylist())
    ep = np.array(t.column("episode_index").to_pylist())
    same = ep[1:] == ep[:-1]
    assert np.allclose(ac[:-1][same], st[1:][same])          # action = the next commanded target
    plan = json.loads((out / "demos" / "pick-0" / "plan.json").read_text())
    assert np.allclose(st[ep == 0][0, :7], plan["positions"][0], atol=1e-5)
    eps = pq.read_table(lr / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["length"] for e in eps] == [int((ep == i).sum()) for i in range(3)]
    tasks = pq.read_table(lr / "meta" / "tasks.parquet")
    assert tasks.column("task").to_pylist() == ["pick_place: green stuffed toy"]
    stats = json.loads((lr / "meta" / "stats.json").read_text())
    assert len(stats["observation.state"]["mean"]) == 8
    with av.open(str(lr / "videos" / "observation.images.sim" / "chunk-000" / "file-000.mp4")) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264" and s.codec_context.pix_fmt == "yuv420p"
        assert sum(1 for _ in c.decode(video=0)) == eps[0]["length"]


def test_a_recording_in_a_dataset_is_imported_by_its_job(tmp_path):
    """A .mcap among the demos: imported into OUT/demos/<id>/bundle by its job; its row says what happened."""
    from test_recordings import TS2, rgbd_topics, write_mcap_file

    from studio.dataset.batch import job_key, run_job

    ds = tmp_path / "ds"
    ds.mkdir()
    write_mcap_file(tmp_path, rgbd_topics(TS2)).rename(ds / "take 1.mcap")
    (demo,) = scan_dataset(ds).demos
    assert demo.kind == "recording" and demo.id == "take_1"
    row = run_job(demo, {}, tmp_path / "out", job_key(demo, {}))
    assert (tmp_path / "out" / "demos" / "take_1" / "bundle" / "meta.json").exists()
    assert row["id"] == "take_1" and row["kind"] == "recording"
    assert row["ok"] or (row["error"] and "\n" not in row["error"] and "internal error" not in row["error"])
    assert run_job(demo, {}, tmp_path / "out", job_key(demo, {}))["run"]["cached"]


def test_an_address_without_a_cluster_is_one_line_not_a_hang():
    import socket

    from studio.dataset.runner import start_ray
    from studio.errors import StudioError

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                       # nothing listens there now
    with pytest.raises(StudioError, match=f"no Ray cluster answers at 127.0.0.1:{port}.*ray start --head"):
        start_ray(1, f"127.0.0.1:{port}")


@pytest.mark.slow
def test_a_batch_job_leaves_no_memoised_entries_behind(tmp_path):
    """A worker runs many demos, none of which can reuse another's memo entries: a job clears them, so the
    worker's memory does not grow up to the memos' caps (docs/dataset.md, worker memory)."""
    from studio.dataset.batch import job_key, run_job
    from studio.memo import _ALL

    shutil.copytree(small_demo("pick_place", 1), tmp_path / "ds" / "pick-1")
    demo = scan_dataset(tmp_path / "ds").demos[0]
    row = run_job(demo, {}, tmp_path / "out", job_key(demo, {}))
    assert row["ok"] and row["plan_valid"] is not None, row
    assert row["run"]["rss_mb"] > 0 and row["run"]["finished"] > 0
    assert {type(m).__name__: len(m) for m in _ALL if len(m)} == {}
