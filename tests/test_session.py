"""The session store: ids, atomic writes, merging patches, concurrent writers."""

from __future__ import annotations

import json
import os
import re
import threading

import pytest

from studio.errors import StudioError
from studio.session import (AnnotationError, InvalidSessionId, SessionExists, SessionNotFound, SessionStore,
                            VersionConflict, validate_id, write_json_atomic)


@pytest.mark.parametrize("bad", ["", "../x", "..", ".", "a/b", "a\\b", "/abs", ".hidden", "-lead", "a b", "x" * 65,
                                 "é", "a.b", None, 3])
def test_bad_ids_are_rejected(bad, tmp_path):
    with pytest.raises(InvalidSessionId):
        validate_id(bad)
    s = SessionStore(tmp_path)
    with pytest.raises(InvalidSessionId):
        s.annotations(bad)
    assert issubclass(InvalidSessionId, StudioError)


@pytest.mark.parametrize("good", ["a", "sample-pick-place", "A_1", "9" * 64])
def test_good_ids(good):
    assert validate_id(good) == good


def test_create_and_list(store, bundle_dir):
    assert store.ids() == ["demo"]
    info = store.info("demo")
    assert (info.frames, info.width, info.height, info.fps) == (20, 160, 120, 30.0)
    assert info.ground_truth and info.version == 1
    ann = store.annotations("demo")
    assert ann == {"version": 1, "contact_windows": None, "box_overrides": {}, "camera": None, "grasp": None,
                   "robot": "panda", "base_xy_yaw": None, "speed": None, "settings": {}}
    with pytest.raises(SessionExists):
        store.create_from_bundle_folder("demo", bundle_dir)
    assert store.open_bundle("demo").color(3).shape == (120, 160, 3)
    # no temp folders left behind
    assert [p.name for p in store.root.iterdir()] == ["demo"]
    assert sorted(p.name for p in store.path("demo").iterdir() if not p.name.startswith(".")) == [
        "annotations.json", "bundle", "history.json"]


def test_missing_session(store):
    with pytest.raises(SessionNotFound):
        store.annotations("nope")
    with pytest.raises(SessionNotFound):
        store.patch("nope", {"robot": "ur5"})
    with pytest.raises(SessionNotFound):
        store.delete("nope")


def test_patch_merges_and_bumps_version(store):
    a = store.patch("demo", {"contact_windows": [[15, 18], [1, 3]]})
    assert a["version"] == 2 and a["contact_windows"] == [[1, 3], [15, 18]]
    a = store.patch("demo", {"settings": {"perception": {"contact": {"threshold": 0.4, "median_window": 7}}}})
    a = store.patch("demo", {"settings": {"perception": {"contact": {"median_window": None}, "trajectory":
                                                         {"smoothing_window": 5}}}, "robot": "ur5"})
    assert a["version"] == 4
    assert a["settings"] == {"perception": {"contact": {"threshold": 0.4}, "trajectory": {"smoothing_window": 5}}}
    assert a["robot"] == "ur5" and a["contact_windows"] == [[1, 3], [15, 18]]
    assert json.loads((store.path("demo") / "annotations.json").read_text()) == a
    a = store.patch("demo", {"grasp": {"frame": 3}})
    a = store.patch("demo", {"grasp": None, "contact_windows": None})
    assert a["grasp"] is None and a["contact_windows"] is None and a["version"] == 6


def test_box_overrides_merge_by_frame(store):
    a = store.patch("demo", {"box_overrides": {"hand": {3: [10, 20, 50, 60]}, "object": {"0": [1, 1, 30, 30]}}})
    assert a["box_overrides"] == {"hand": {"3": [10.0, 20.0, 50.0, 60.0]}, "object": {"0": [1.0, 1.0, 30.0, 30.0]}}
    a = store.patch("demo", {"box_overrides": {"hand": {"7": [0, 0, 5, 5], "3": None}}})
    assert a["box_overrides"]["hand"] == {"7": [0.0, 0.0, 5.0, 5.0]}
    a = store.patch("demo", {"box_overrides": {"hand": {"7": None}, "object": None}})
    assert a["box_overrides"] == {}


def test_camera_override(store):
    import numpy as np

    from studio.session import with_camera

    b = store.open_bundle("demo")
    K = (b.meta.K * [[1.1], [1.1], [1]]).tolist()
    T = b.meta.T_world_camera.copy()
    T[2, 3] += 0.05
    a = store.patch("demo", {"camera": {"K": K, "T_world_camera": T.tolist()}})
    assert np.allclose(a["camera"]["K"], K)
    pb = with_camera(b, a["camera"])
    assert np.allclose(pb.meta.K, K) and np.allclose(pb.meta.T_world_camera, T)
    assert not np.allclose(b.meta.K, K)  # the stored bundle (and meta.json) is untouched
    assert json.loads((store.bundle_path("demo") / "meta.json").read_text())["K"] == b.meta.K.tolist()
    assert np.array_equal(pb.color(2), b.color(2)) and with_camera(b, None) is b
    a = store.patch("demo", {"camera": {"K": K}})
    assert "T_world_camera" not in a["camera"]
    assert store.patch("demo", {"camera": None})["camera"] is None


@pytest.mark.parametrize("fields", [
    {"nope": 1}, {"contact_windows": [[5, 2]]}, {"contact_windows": [[0, 20]]}, {"contact_windows": [[-1, 2]]},
    {"contact_windows": [[1.5, 2]]}, {"contact_windows": "x"}, {"contact_windows": [[1, 5], [5, 9]]},
    {"robot": "hal9000"}, {"settings": 3}, {"grasp": 2},
    {"settings": {"perception": {"contact": {"threshold": 7}}}}, {"settings": {"nonsense": 1}},
    {"box_overrides": {"foot": {"1": [0, 0, 1, 1]}}}, {"box_overrides": {"hand": {"99": [0, 0, 1, 1]}}},
    {"box_overrides": {"hand": {"x": [0, 0, 1, 1]}}}, {"box_overrides": {"hand": {"1": [5, 5, 2, 9]}}},
    {"box_overrides": {"hand": {"1": [0, 0, 500, 10]}}}, {"box_overrides": {"hand": {"1": [0, 0, 1]}}},
    {"box_overrides": []}, {"camera": {"K": [[0, 0, 1], [0, 1, 1], [0, 0, 1]]}},
    {"camera": {"T_world_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}, {"camera": {"f": 1}},
])
def test_bad_patch(store, fields):
    with pytest.raises(AnnotationError):
        store.patch("demo", fields)
    assert store.annotations("demo")["version"] == 1
    assert store.history("demo") == {"undo": [], "redo": []}


def test_version_conflict(store):
    store.patch("demo", {"robot": "ur5"}, base_version=1)
    with pytest.raises(VersionConflict):
        store.patch("demo", {"robot": "panda"}, base_version=1)


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "a.json"
    write_json_atomic(p, {"v": 1})
    with pytest.raises(TypeError):  # not serialisable: nothing touches the disk
        write_json_atomic(p, {"v": object()})
    assert json.loads(p.read_text()) == {"v": 1}

    def boom(*a, **k):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_json_atomic(p, {"v": 2})
    monkeypatch.undo()
    assert json.loads(p.read_text()) == {"v": 1}
    assert [x.name for x in tmp_path.iterdir()] == ["a.json"]  # temp file removed
    write_json_atomic(p, {"v": 3})
    assert json.loads(p.read_text()) == {"v": 3}


def test_concurrent_patches_keep_every_update(store):
    n_threads, per_thread = 4, 5  # 20 frames: one box override per (thread, step)
    errors = []

    def worker(k):
        try:
            for j in range(per_thread):
                store.patch("demo", {"box_overrides": {"hand": {str(k * per_thread + j): [k, j, k + 10, j + 10]}}},
                            label=f"t{k}-{j}")
        except Exception as e:  # pragma: no cover
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    ann = store.annotations("demo")
    assert ann["version"] == 1 + n_threads * per_thread
    assert len(ann["box_overrides"]["hand"]) == n_threads * per_thread
    # the history is consistent with what was written: undoing every step gives the start back
    assert len(store.history("demo")["undo"]) == n_threads * per_thread
    for _ in range(n_threads * per_thread):
        store.undo("demo")
    ann = store.annotations("demo")
    assert ann["box_overrides"] == {} and ann["version"] == 1 + 2 * n_threads * per_thread


def test_two_stores_on_one_folder_share_the_file_lock(store):
    other = SessionStore(store.root)  # another process would look like this: separate thread locks
    errors = []

    def worker(s, tag):
        try:
            for j in range(10):
                s.patch("demo", {"box_overrides": {tag: {str(j): [0, 0, j + 1, j + 1]}}})
        except Exception as e:  # pragma: no cover
            errors.append(e)

    ts = [threading.Thread(target=worker, args=(s, tag)) for s, tag in ((store, "hand"), (other, "object"))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    ann = store.annotations("demo")
    assert ann["version"] == 21 and len(ann["box_overrides"]["hand"]) == 10 and len(ann["box_overrides"]["object"]) == 10


def test_undo_redo(store):
    from studio.session import NothingToUndo

    with pytest.raises(NothingToUndo):
        store.undo("demo")
    store.patch("demo", {"contact_windows": [[2, 6]]}, label="add window")
    store.patch("demo", {"settings": {"perception": {"contact": {"threshold": 0.5}}}}, label="threshold 0.50")
    store.patch("demo", {"box_overrides": {"hand": {"4": [1, 2, 30, 40]}}}, label="hand box")
    assert store.history("demo") == {"undo": ["add window", "threshold 0.50", "hand box"], "redo": []}
    a = store.undo("demo")
    assert a["box_overrides"] == {} and a["version"] == 5 and a["settings"]["perception"]["contact"]["threshold"] == 0.5
    a = store.undo("demo")
    assert a["settings"] == {} and a["contact_windows"] == [[2, 6]]
    assert store.history("demo") == {"undo": ["add window"], "redo": ["hand box", "threshold 0.50"]}
    a = store.redo("demo")
    assert a["settings"]["perception"]["contact"]["threshold"] == 0.5 and a["box_overrides"] == {}
    # the history lives in the session folder: another store (process) sees it
    other = SessionStore(store.root)
    assert other.history("demo") == {"undo": ["add window", "threshold 0.50"], "redo": ["hand box"]}
    # a new edit drops what could be redone
    other.patch("demo", {"robot": "ur5"}, label="robot")
    assert store.history("demo")["redo"] == []
    with pytest.raises(NothingToUndo):
        store.redo("demo")
    for _ in range(3):
        a = store.undo("demo")
    assert a["contact_windows"] is None and a["settings"] == {} and a["robot"] == "panda"
    assert json.loads((store.path("demo") / "annotations.json").read_text()) == a


def test_a_drag_is_one_undo_step(store):
    for end in range(8, 14):
        store.patch("demo", {"contact_windows": [[5, end]]}, label="move window 1", coalesce="window-0")
    store.patch("demo", {"robot": "ur5"}, label="robot")
    store.patch("demo", {"contact_windows": [[5, 15]]}, label="move window 1", coalesce="window-0")
    assert store.history("demo")["undo"] == ["move window 1", "robot", "move window 1"]
    assert store.undo("demo")["contact_windows"] == [[5, 13]]
    store.undo("demo")
    a = store.undo("demo")
    assert a["contact_windows"] is None  # the whole drag in one step
    assert store.redo("demo")["contact_windows"] == [[5, 13]]


def test_undo_notifies_listeners(store):
    events = []
    store.subscribe(lambda ev, sid, ann: events.append((ev, ann["version"], ann["robot"])))
    store.patch("demo", {"robot": "ur5"})
    store.undo("demo")
    store.redo("demo")
    assert events == [("patched", 2, "ur5"), ("patched", 3, "panda"), ("patched", 4, "ur5")]


def test_concurrent_undo_and_edits_keep_history_consistent(store):
    """Two threads, one editing and one undoing: every write goes through the lock, so undoing what is
    left afterwards always ends at the start."""
    from studio.session import NothingToUndo

    errors = []

    def editor():
        try:
            for j in range(12):
                store.patch("demo", {"box_overrides": {"object": {str(j): [0, 0, 10 + j, 10]}}}, label=f"e{j}")
        except Exception as e:  # pragma: no cover
            errors.append(e)

    def undoer():
        try:
            for _ in range(6):
                try:
                    store.undo("demo")
                except NothingToUndo:
                    pass
        except Exception as e:  # pragma: no cover
            errors.append(e)

    ts = [threading.Thread(target=editor), threading.Thread(target=undoer)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    while store.history("demo")["undo"]:
        store.undo("demo")
    assert store.annotations("demo")["box_overrides"] == {}


def test_listeners_and_delete(store, bundle_dir):
    events = []
    unsub = store.subscribe(lambda ev, sid, ann: events.append((ev, sid, ann and ann["version"])))
    store.patch("demo", {"robot": "ur5"})
    store.create_from_bundle_folder("second", bundle_dir)
    store.delete("demo")
    unsub()
    store.patch("second", {"robot": "ur5"})
    assert events == [("patched", "demo", 2), ("created", "second", 1), ("deleted", "demo", None)]
    assert store.ids() == ["second"]
    assert not store.path("demo").exists()


def test_session_without_ground_truth(tmp_path, make_bundle):
    src = make_bundle(tmp_path / "b", frames=5, ground_truth=False)
    s = SessionStore(tmp_path / "s")
    s.create_from_bundle_folder("x", src)
    assert s.annotations("x")["contact_windows"] is None  # the detected windows are used
    assert not s.info("x").ground_truth


def test_old_annotations_get_the_new_fields(store):
    p = store.path("demo") / "annotations.json"
    p.write_text(json.dumps({"version": 3, "contact_windows": [[1, 2]], "box_overrides": {}, "grasp": None,
                             "robot": "panda", "settings": {}}))
    a = store.annotations("demo")
    assert a["camera"] is None and a["version"] == 3
    assert a["base_xy_yaw"] is None and a["speed"] is None


def test_robot_base_and_speed_are_annotations(store):
    a = store.patch("demo", {"base_xy_yaw": [0.1, 0.45, 270.0], "speed": 0.5}, label="place robot")
    assert a["base_xy_yaw"] == [0.1, 0.45, -90.0] and a["speed"] == 0.5      # yaw wrapped to [-180, 180)
    for bad, words in (({"base_xy_yaw": [0.1, 0.4]}, "[x, y, yaw]"), ({"base_xy_yaw": [10.0, 0.0, 0.0]}, "metres"),
                       ({"base_xy_yaw": [0.0, float("nan"), 0.0]}, "finite"), ({"speed": 0.0}, "(0, 1]"),
                       ({"speed": 2}, "(0, 1]"), ({"speed": "fast"}, "number")):
        with pytest.raises(AnnotationError, match=re.escape(words)):
            store.patch("demo", bad)
    assert store.annotations("demo")["version"] == a["version"]               # a refused edit changes nothing
    b = store.patch("demo", {"base_xy_yaw": None, "speed": None})
    assert b["base_xy_yaw"] is None and b["speed"] is None
    assert store.undo("demo")["speed"] == 0.5


def test_invalid_bundle_creates_nothing(tmp_path):
    from studio.errors import BundleError

    (tmp_path / "empty").mkdir()
    s = SessionStore(tmp_path / "s")
    with pytest.raises(BundleError):
        s.create_from_bundle_folder("x", tmp_path / "empty")
    assert list(s.root.iterdir()) == []


# -- zip unpacking -----------------------------------------------------------------------------------
def _zip(path, entries):
    """Write a zip: entries are (name, bytes) or (name, bytes, ZipInfo-tweak)."""
    import zipfile

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data, *tweak in entries:
            info = zipfile.ZipInfo(name)
            info.compress_type = zipfile.ZIP_DEFLATED
            if tweak:
                tweak[0](info)
            zf.writestr(info, data)
    return path


def _symlink(info):
    import stat

    info.external_attr = (stat.S_IFLNK | 0o777) << 16


@pytest.mark.parametrize("name, tweak, message", [
    ("../escape.txt", None, "'..'"), ("a/../../escape.txt", None, "'..'"), ("/etc/passwd", None, "absolute"),
    ("C:/x.txt", None, "absolute"), ("..\\escape.txt", None, "'..'"), ("link", _symlink, "symbolic link"),
])
def test_safe_unzip_refuses_escapes(tmp_path, name, tweak, message):
    from studio.session import UploadError, safe_unzip

    z = _zip(tmp_path / "a.zip", [("ok.txt", b"fine")] + [(name, b"../../etc", tweak)] if tweak else
             [("ok.txt", b"fine"), (name, b"bad")])
    with pytest.raises(UploadError, match=message):
        safe_unzip(z, tmp_path / "out")
    assert not (tmp_path / "escape.txt").exists() and not (tmp_path.parent / "escape.txt").exists()
    assert not (tmp_path / "out").exists()  # refused before anything is written


def test_safe_unzip_limits(tmp_path):
    from studio.session import UploadLimits, UploadTooLarge, safe_unzip

    bomb = _zip(tmp_path / "bomb.zip", [("zeros.bin", b"\0" * (8 << 20))])
    assert bomb.stat().st_size < 100_000
    with pytest.raises(UploadTooLarge, match="unpacks to"):
        safe_unzip(bomb, tmp_path / "out", UploadLimits(max_unpacked_bytes=1 << 20))
    many = _zip(tmp_path / "many.zip", [(f"f{k}.txt", b"x") for k in range(30)])
    with pytest.raises(UploadTooLarge, match="entries"):
        safe_unzip(many, tmp_path / "out2", UploadLimits(max_entries=20))
    n = safe_unzip(many, tmp_path / "out3", UploadLimits(max_entries=30))
    assert n == 30 and len(list((tmp_path / "out3").iterdir())) == 30


def test_safe_unzip_counts_real_bytes_not_the_header(tmp_path):
    """A zip whose header understates an entry's size cannot unpack past the limit."""
    import zipfile

    from studio.session import UploadError, UploadLimits, safe_unzip

    z = _zip(tmp_path / "liar.zip", [("big.bin", b"\0" * (4 << 20))])
    raw = bytearray(z.read_bytes())
    with zipfile.ZipFile(z) as zf:
        info = zf.infolist()[0]
    # patch the uncompressed size in the central directory and the local header to 10 bytes
    for sig in (b"PK\x01\x02", b"PK\x03\x04"):
        at = raw.find(sig)
        off = 24 if sig == b"PK\x01\x02" else 22
        raw[at + off:at + off + 4] = (10).to_bytes(4, "little")
    z.write_bytes(bytes(raw))
    with pytest.raises(UploadError):
        safe_unzip(z, tmp_path / "out", UploadLimits(max_unpacked_bytes=1 << 20))
    assert info.file_size == 4 << 20


def test_safe_unzip_unwritable_names_are_a_clear_error(tmp_path):
    from studio.session import UploadError, safe_unzip

    z = _zip(tmp_path / "long.zip", [("x" * 300 + ".png", b"1")])
    with pytest.raises(UploadError, match="cannot be written"):
        safe_unzip(z, tmp_path / "out")
    z = _zip(tmp_path / "clash.zip", [("a", b"file"), ("a/b.png", b"1")])
    with pytest.raises(UploadError):
        safe_unzip(z, tmp_path / "out2")
