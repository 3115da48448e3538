"""Bundle loading and validation: every defect gives one clear message naming the file and the fix."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from studio.errors import BundleError
from studio.io import BundleMeta, BundleWriter, open_bundle
from studio.transforms import look_at

H, W, N = 48, 64, 5


def _meta(**over) -> BundleMeta:
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    base = dict(fps=30.0, width=W, height=H, K=K, depth_scale=0.001,
                T_world_camera=look_at([0, -0.6, 1.3], [0, 0, 0.75]), object_prompt="green stuffed toy")
    base.update(over)
    return BundleMeta(**base)


@pytest.fixture()
def bundle(tmp_path: Path) -> Path:
    w = BundleWriter(tmp_path / "b", _meta())
    for k in range(N):
        rgb = np.full((H, W, 3), 40 * k, np.uint8)
        rgb[:, :, 1] = np.arange(W, dtype=np.uint8)[None, :]
        depth = np.full((H, W), 800 + k, np.uint16)
        depth[:4, :4] = 0
        w.add(rgb, depth)
    return w.close({"contact_windows": [[1, 3]]})


def _problems(path: Path) -> list[str]:
    with pytest.raises(BundleError) as e:
        open_bundle(path, deep=True)
    return e.value.problems


def _edit_meta(path: Path, **changes) -> None:
    meta = json.loads((path / "meta.json").read_text())
    for k, v in changes.items():
        if v is None:
            meta.pop(k)
        else:
            meta[k] = v
    (path / "meta.json").write_text(json.dumps(meta))


def test_valid_bundle_loads_lazily_and_reads_frames(bundle: Path):
    b = open_bundle(bundle, deep=True)
    assert len(b) == N and b.has_depth and b.meta.object_prompt == "green stuffed toy"
    assert b.color(2).shape == (H, W, 3) and b.color(2)[0, 0, 0] == 80
    d = b.depth(3)
    assert d.dtype == np.float32 and np.isnan(d[0, 0]) and d[10, 10] == pytest.approx(0.803)
    assert b.ground_truth() == {"contact_windows": [[1, 3]]}
    s = b.summary()
    assert s["frames"] == N and 0.98 < s["depth_coverage"] < 1.0
    with pytest.raises(IndexError):
        b.color(N)


def test_writer_is_atomic(tmp_path: Path):
    w = BundleWriter(tmp_path / "x", _meta())
    w.add(np.zeros((H, W, 3), np.uint8), None)
    w.abort()
    assert not (tmp_path / "x").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(BundleError, match="colour must be uint8"):
        BundleWriter(tmp_path / "y", _meta()).add(np.zeros((H, W), np.uint8), None)


@pytest.mark.parametrize("change, expect", [
    ({"K": [[1, 0], [0, 1]]}, "'K' must be a 3x3"),
    ({"K": [[-5, 0, 3], [0, 60, 2], [0, 0, 1]]}, "focal lengths must be positive"),
    ({"T_world_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "not a rigid transform"),
    ({"T_world_camera": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "must be a 4x4"),
    ({"fps": 0}, "'fps' must be > 0"),
    ({"fps": -30}, "'fps' must be > 0"),
    ({"fps": None}, "'fps' is missing"),
    ({"depth_scale": 0}, "'depth_scale' must be > 0"),
    ({"object_prompt": ""}, "'object_prompt' must be a non-empty"),
    ({"width": 65}, "differs from meta.json's 65x48"),
])
def test_meta_defects(bundle: Path, change, expect):
    _edit_meta(bundle, **change)
    assert any(expect in p for p in _problems(bundle)), _problems(bundle)


def test_missing_and_malformed_meta(bundle: Path):
    (bundle / "meta.json").write_text("{not json")
    assert "not valid JSON" in _problems(bundle)[0]
    (bundle / "meta.json").unlink()
    assert "meta.json: missing" in _problems(bundle)[0]


def test_missing_folder_and_file(tmp_path: Path, bundle: Path):
    assert "no such folder" in _problems(tmp_path / "nope")[0]
    assert "is a file" in _problems(bundle / "meta.json")[0]


def test_count_mismatch(bundle: Path):
    (bundle / "depth" / f"{N - 1:06d}.png").unlink()
    assert any("depth/ has 4 frames but colour has 5" in p for p in _problems(bundle))


def test_numbering_gap(bundle: Path):
    (bundle / "color" / "000002.png").rename(bundle / "color" / "000009.png")
    probs = _problems(bundle)
    assert any("color/: frame numbering has gaps (missing 000002" in p for p in probs)


def test_truncated_image(bundle: Path):
    p = bundle / "color" / "000001.png"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    assert any("color/000001.png" in q and ("truncated" in q or "cannot be read" in q) for q in _problems(bundle))


def test_wrong_depth_dtype(bundle: Path):
    cv2.imwrite(str(bundle / "depth" / "000000.png"), np.zeros((H, W), np.uint8))
    assert any("depth/000000.png: depth must be a single-channel uint16" in p for p in _problems(bundle))


def test_size_mismatch_of_one_frame(bundle: Path):
    cv2.imwrite(str(bundle / "color" / "000002.png"), np.zeros((H, W + 2, 3), np.uint8))
    assert any("color/000002.png: size 66x48 differs" in p for p in _problems(bundle))


def test_empty_bundle(bundle: Path):
    shutil.rmtree(bundle / "color")
    assert any("bundle is empty" in p for p in _problems(bundle))


def test_several_defects_are_all_listed(bundle: Path):
    _edit_meta(bundle, fps=0)
    (bundle / "depth" / "000004.png").unlink()
    probs = _problems(bundle)
    assert len(probs) >= 2


def test_cli_info_prints_summary_and_problems(bundle: Path, capsys):
    assert main(["info", str(bundle), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == N and out["fps"] == 30.0
    _edit_meta(bundle, K=[[1, 2]])
    assert main(["info", str(bundle)]) == 2
    err = capsys.readouterr().err
    assert "'K' must be a 3x3" in err and "Traceback" not in err


def test_cli_info_subprocess_has_no_traceback(bundle: Path):
    (bundle / "meta.json").write_text("[1, 2")
    r = subprocess.run([sys.executable, "-m", "app.cli", "info", str(bundle)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "meta.json: not valid JSON" in r.stderr and "Traceback" not in r.stderr


def test_mp4_colour(tmp_path: Path, bundle: Path):
    frames = [open_bundle(bundle).color(k) for k in range(N)]
    shutil.rmtree(bundle / "color")
    vw = cv2.VideoWriter(str(bundle / "color.mp4"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (W, H))
    if not vw.isOpened():
        pytest.skip("this OpenCV build writes no MJPG mp4")
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    b = open_bundle(bundle)
    assert len(b) == N
    assert np.abs(b.color(3).astype(int) - frames[3].astype(int)).mean() < 8
    assert np.abs(b.color(1).astype(int) - frames[1].astype(int)).mean() < 8   # seeking backwards


# -- decoded-frame cache -------------------------------------------------------------------------
def test_frame_cache_reads_the_same_frames_and_follows_the_files(bundle: Path, tmp_path: Path, monkeypatch):
    from studio.io.bundle import frame_cache_dir

    cache = tmp_path / "frames"
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(cache))
    assert frame_cache_dir() == cache
    plain = open_bundle(bundle)
    assert not plain.frame_cache_open                      # nothing decoded yet: lazy PNG reads
    ref = [(plain.color(k).copy(), plain.depth_raw(k).copy(), plain.depth(k)) for k in range(N)]
    b = open_bundle(bundle)
    assert b.write_frame_cache(threads=2) and b.frame_cache_open
    assert sorted(p.suffix for p in cache.iterdir()) == [".npy", ".npy"]
    again = open_bundle(bundle)                             # another process would see the same files
    assert again.frame_cache_open
    for k in range(N):
        for x in (b, again):
            assert np.array_equal(x.color(k), ref[k][0]) and x.color(k).dtype == np.uint8
            assert np.array_equal(x.depth_raw(k), ref[k][1]) and x.depth_raw(k).dtype == np.uint16
            assert np.array_equal(x.depth(k), ref[k][2], equal_nan=True)
    with pytest.raises(IndexError):
        again.color(N)
    # a replaced frame file (new size / mtime) is a different bundle content: the cache is not used
    rgb = np.zeros((H, W, 3), np.uint8)
    cv2.imwrite(str(bundle / "color" / "000002.png"), rgb)
    changed = open_bundle(bundle)
    assert not changed.frame_cache_open and changed.color(2).max() == 0
    assert changed.write_frame_cache() and changed.color(2).max() == 0 and changed.frame_cache_open


def test_frame_cache_off_budget_and_eviction(bundle: Path, tmp_path: Path, monkeypatch):
    from studio.io.bundle import frame_cache_dir

    monkeypatch.setenv("STUDIO_FRAME_CACHE", "off")
    assert frame_cache_dir() is None
    b = open_bundle(bundle)
    assert not b.write_frame_cache() and not b.frame_cache_open and b.color(1)[0, 0, 0] == 40
    cache = tmp_path / "frames"
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(cache))
    monkeypatch.setenv("STUDIO_FRAME_CACHE_GB", str(b.frame_cache_bytes() / 2 / 1024 ** 3))
    assert not open_bundle(bundle).write_frame_cache()     # larger than the budget: frames stay lazy
    monkeypatch.setenv("STUDIO_FRAME_CACHE_GB", str(1.5 * b.frame_cache_bytes() / 1024 ** 3))
    cache.mkdir()
    old = [cache / "0123456789abcdef01234567.color.npy", cache / "0123456789abcdef01234567.depth.npy"]
    for p in old:
        np.save(p, np.zeros(b.frame_cache_bytes() // 2, np.uint8))
    assert open_bundle(bundle).write_frame_cache()          # the older entry is evicted to make room
    assert not any(p.exists() for p in old) and len(list(cache.glob("*.npy"))) == 2
    # a truncated cache file is not used, and is rewritten
    for p in cache.glob("*.npy"):
        p.write_bytes(p.read_bytes()[:200])
    b2 = open_bundle(bundle)
    assert not b2.frame_cache_open and b2.write_frame_cache() and b2.color(1)[0, 0, 0] == 40


def test_depth_view_converts_only_what_is_read(bundle: Path):
    b = open_bundle(bundle)
    d, v = b.depth(3), b.depth_view(3)
    assert v.shape == d.shape and v.dtype == np.float32 and v.ndim == 2
    assert np.array_equal(v[2:30:2, 1:50:3], d[2:30:2, 1:50:3], equal_nan=True)
    assert np.isnan(v[0, 0]) and v[10, 10] == d[10, 10]
    assert np.array_equal(np.asarray(v), d, equal_nan=True) and np.array_equal(v.copy(), d, equal_nan=True)
    assert np.nanmax(v) == np.nanmax(d)


def test_frame_cache_written_in_the_background_serves_frames_meanwhile(tmp_path: Path, monkeypatch):
    import threading

    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    n = 24
    w = BundleWriter(tmp_path / "long", _meta())
    rng = np.random.default_rng(0)
    for _ in range(n):
        w.add(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), rng.integers(0, 4000, (H, W), dtype=np.uint16))
    path = w.close()
    monkeypatch.setenv("STUDIO_FRAME_CACHE", "off")
    ref = open_bundle(path)
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    b = open_bundle(path)
    assert b.write_frame_cache(threads=2, wait=False)
    bad: list[int] = []

    def reader(order):
        for k in order:
            if not (np.array_equal(b.color(k), ref.color(k)) and np.array_equal(b.depth_raw(k), ref.depth_raw(k))):
                bad.append(k)

    ts = [threading.Thread(target=reader, args=(o,)) for o in (range(n - 1, -1, -1), range(0, n, 3))]
    for t in ts:
        t.start()
    reader(range(n))
    for t in ts:
        t.join()
    assert not bad
    assert b._fill is None or b._fill.join()
    assert b.frame_cache_open and open_bundle(path).frame_cache_open
    # a truncated frame: the background cache is abandoned, that frame reports its problem, others read
    (tmp_path / "frames").joinpath("x").write_text("")
    for p in (tmp_path / "frames").glob("*.npy"):
        p.unlink()
    f = path / "color" / "000007.png"
    f.write_bytes(f.read_bytes()[:100])
    c = open_bundle(path)
    assert c.write_frame_cache(wait=False)
    with pytest.raises(BundleError, match="000007.png"):
        for k in range(n):
            c.color(k)
    assert not c.write_frame_cache() and not c.frame_cache_open
    assert np.array_equal(c.color(8), ref.color(8))
    assert not list((tmp_path / "frames").glob("*.npy")) and not list((tmp_path / "frames").glob(".*.tmp"))


def test_writer_fills_the_frame_cache_from_the_frames_it_writes(tmp_path: Path, monkeypatch):
    """Ingest: BundleWriter(frame_cache=True) leaves a decoded-frame cache equal to what decoding gives,
    under the bundle's final path (an existing bundle replaced); JPEG colour gets none (lossy)."""
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    rng = np.random.default_rng(1)
    frames = [(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), rng.integers(0, 4000, (H, W), dtype=np.uint16))
              for _ in range(6)]
    for _ in range(2):          # the second write replaces the bundle: a new key, a new cache
        w = BundleWriter(tmp_path / "ingest", _meta(), frame_cache=True)
        for rgb, dep in frames:
            w.add(rgb, dep)
        path = w.close()
        b = open_bundle(path)
        assert b.frame_cache_open
        for k, (rgb, dep) in enumerate(frames):
            assert np.array_equal(b.color(k), rgb) and np.array_equal(b.depth_raw(k), dep)
    monkeypatch.setenv("STUDIO_FRAME_CACHE", "off")
    plain = open_bundle(path)
    assert not plain.frame_cache_open and np.array_equal(plain.color(3), frames[3][0])
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    assert not list((tmp_path / "frames").glob(".*.tmp"))
    w = BundleWriter(tmp_path / "jpeg", _meta(), jpeg=True, frame_cache=True)
    w.add(*frames[0])
    assert not open_bundle(w.close()).frame_cache_open
    w = BundleWriter(tmp_path / "aborted", _meta(), frame_cache=True)
    w.add(*frames[0])
    w.abort()
    assert not list((tmp_path / "frames").glob(".*.tmp"))


def test_background_fill_is_shared_and_stopped(bundle: Path, tmp_path: Path, monkeypatch):
    """fill_frame_cache_background (an upload) and a bundle opened meanwhile share one fill; stop_frame_fills
    abandons fills in progress and joins their threads."""
    from studio.io.bundle import _FILLS, fill_frame_cache_background, stop_frame_fills

    monkeypatch.setenv("STUDIO_FRAME_CACHE", "off")
    ref = open_bundle(bundle)
    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    assert fill_frame_cache_background(bundle)
    other = open_bundle(bundle)
    if not other.frame_cache_open:
        assert other.write_frame_cache(wait=False)
        fill = other._fill
        assert fill is None or len(fill.bundles) == 2      # joined the fill in progress, no second decode
    assert all(np.array_equal(other.color(k), ref.color(k)) for k in range(N))
    assert other.write_frame_cache() and other.frame_cache_open
    assert not fill_frame_cache_background(bundle)           # there already
    assert not _FILLS
    for p in (tmp_path / "frames").glob("*.npy"):
        p.unlink()
    c = open_bundle(bundle)
    assert c.write_frame_cache(threads=1, wait=False)
    threads = list(c._fill.threads) if c._fill is not None else []
    stop_frame_fills()
    assert not _FILLS and not any(t.is_alive() for t in threads)
    assert np.array_equal(c.color(2), ref.color(2))       # decoded on demand after the abandoned fill
