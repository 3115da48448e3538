"""The simulation video as browsers play it: H.264 / yuv420p / even sizes written with PyAV, checked by
FFmpeg's own reading (PyAV), and played in headless Chromium's ``<video>`` (its currentTime advances)."""

from __future__ import annotations

import stat
import time
from pathlib import Path

import numpy as np
import pytest

from studio.exports import ExportError, file_mode
from studio.exports.video import H264Writer, even_size, probe, to_browser_mp4

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _mp4v(path: Path, n: int = 45, w: int = 161, h: int = 121) -> Path:
    """What the simulator writes: OpenCV's mp4v (MPEG-4 Part 2), here at odd sizes."""
    import cv2

    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    for i in range(n):
        img = np.full((h, w, 3), 40, np.uint8)
        img[:, (3 * i) % w:(3 * i) % w + 12] = (20, 200, 240)
        vw.write(img)
    vw.release()
    return path


def test_reencoded_video_is_h264_yuv420p_even_sized(tmp_path):
    src = _mp4v(tmp_path / "raw.mp4")
    assert probe(src).codec == "mpeg4"
    out = tmp_path / "sim.mp4"
    assert to_browser_mp4(src, out) == 45
    info = probe(out)
    assert (info.codec, info.pix_fmt, info.width, info.height, info.frames) == ("h264", "yuv420p", 160, 120, 45)
    assert info.fps == pytest.approx(30.0)
    assert even_size(161, 121) == (160, 120)
    with pytest.raises(ExportError, match="cannot be re-encoded"):
        (tmp_path / "bad.mp4").write_bytes(b"not a video")
        to_browser_mp4(tmp_path / "bad.mp4", tmp_path / "x.mp4")


def test_writer_keeps_the_picture(tmp_path):
    import av

    frames = [np.full((64, 96, 3), (10 * i, 255 - 10 * i, 128), np.uint8) for i in range(10)]
    with H264Writer(tmp_path / "v.mp4", 25.0, 96, 64) as w:
        for f in frames:
            w.write(f)
    with av.open(str(tmp_path / "v.mp4")) as c:
        back = [fr.to_ndarray(format="rgb24") for fr in c.decode(video=0)]
    assert len(back) == 10
    assert max(np.abs(a.astype(int) - b).mean() for a, b in zip(back, frames, strict=True)) < 3


def test_mp4_export_is_0644_under_umask_022(tmp_path):
    """The simulation video goes through the same atomic write as every export: the process umask decides."""
    import os

    from studio.exports.files import _video_to

    old = os.umask(0o022)
    try:
        _video_to(tmp_path / "a.mp4", lambda p: _mp4v(p))
        assert stat.S_IMODE((tmp_path / "a.mp4").stat().st_mode) == 0o644 == file_mode()
        os.umask(0o027)
        _video_to(tmp_path / "b.mp4", lambda p: _mp4v(p))
        assert stat.S_IMODE((tmp_path / "b.mp4").stat().st_mode) == 0o640
    finally:
        os.umask(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mp4", "b.mp4"]     # no temporary left behind


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")
def test_chromium_plays_the_exported_video(tmp_path):
    from playwright.sync_api import sync_playwright

    src = _mp4v(tmp_path / "raw.mp4", n=90, w=320, h=240)
    to_browser_mp4(src, tmp_path / "sim.mp4")
    (tmp_path / "page.html").write_text('<video id="v" muted playsinline src="sim.mp4"></video>')
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = b.new_page()
            page.goto((tmp_path / "page.html").as_uri())
            refused = page.evaluate("() => document.getElementById('v').play().then(() => null, e => String(e))")
            assert refused is None, f"Chromium refused the video: {refused}"     # what it says to OpenCV's mp4v
            t0 = time.monotonic()
            state = None
            while time.monotonic() - t0 < 15:
                state = page.evaluate("() => { const v = document.getElementById('v'); return [v.currentTime, "
                                      "v.error && v.error.code, v.videoWidth, v.readyState]; }")
                if state[0] > 0.5:
                    break
                time.sleep(0.2)
        finally:
            b.close()
    assert state[1] is None, f"Chromium refused the video (MediaError code {state[1]})"
    assert state[2] == 320 and state[0] > 0.5, f"the video did not play: currentTime {state[0]}"
