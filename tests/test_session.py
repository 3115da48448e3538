"""The session store: ids, atomic writes, merging patches, concurrent writers."""

from __future__ import annotations

import json
import os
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
    assert ann == {"version": 1, "contact_windows": [[5, 12]], "box_overrides": {}, "grasp": None, "robot": "panda",
                   "settings": {}}
    with pytest.raises(SessionExists):
        store.create_from_bundle_folder("demo", bundle_dir)
    assert store.open_bundle("demo").color(3).shape == (120, 160, 3)
    # no temp folders left behind
    assert [p.name for p in store.root.iterdir()] == ["demo"]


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
    a = store.patch("demo", {"settings": {"smooth": {"sigma": 2}, "fps": 10}})
    a = store.patch("demo", {"settings": {"smooth": {"window": 5}, "fps": None}, "robot": "ur5"})
    assert a["version"] == 4
    assert a["settings"] == {"smooth": {"sigma": 2, "window": 5}}
    assert a["robot"] == "ur5" and a["contact_windows"] == [[1, 3], [15, 18]]
    assert json.loads((store.path("demo") / "annotations.json").read_text()) == a
    a = store.patch("demo", {"grasp": {"frame": 3}})
    a = store.patch("demo", {"grasp": None})
    assert a["grasp"] is None and a["version"] == 6


@pytest.mark.parametrize("fields", [{"nope": 1}, {"contact_windows": [[5, 2]]}, {"contact_windows": [[0, 20]]},
                                    {"contact_windows": [[-1, 2]]}, {"contact_windows": [[1.5, 2]]},
                                    {"contact_windows": "x"}, {"robot": "hal9000"}, {"settings": 3}, {"grasp": 2}])
def test_bad_patch(store, fields):
    with pytest.raises(AnnotationError):
        store.patch("demo", fields)
    assert store.annotations("demo")["version"] == 1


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
    n_threads, per_thread = 8, 10
    errors = []

    def worker(k):
        try:
            for j in range(per_thread):
                store.patch("demo", {"settings": {f"t{k}_{j}": j}})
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
    assert len(ann["settings"]) == n_threads * per_thread


def test_two_stores_on_one_folder_share_the_file_lock(store):
    other = SessionStore(store.root)  # another process would look like this: separate thread locks
    errors = []

    def worker(s, tag):
        try:
            for j in range(15):
                s.patch("demo", {"settings": {f"{tag}{j}": j}})
        except Exception as e:  # pragma: no cover
            errors.append(e)

    ts = [threading.Thread(target=worker, args=(s, tag)) for s, tag in ((store, "a"), (other, "b"))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors
    ann = store.annotations("demo")
    assert ann["version"] == 31 and len(ann["settings"]) == 30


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


def test_session_without_ground_truth_has_no_windows(tmp_path, make_bundle):
    src = make_bundle(tmp_path / "b", frames=5, ground_truth=False)
    s = SessionStore(tmp_path / "s")
    s.create_from_bundle_folder("x", src)
    assert s.annotations("x")["contact_windows"] == []
    assert not s.info("x").ground_truth


def test_invalid_bundle_creates_nothing(tmp_path):
    from studio.errors import BundleError

    (tmp_path / "empty").mkdir()
    s = SessionStore(tmp_path / "s")
    with pytest.raises(BundleError):
        s.create_from_bundle_folder("x", tmp_path / "empty")
    assert list(s.root.iterdir()) == []
