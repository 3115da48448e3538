"""Video that browsers, Foxglove and LeRobot play: H.264 (libx264 from PyAV's wheels), yuv420p, even width and
height, ``+faststart`` (the index first, so a browser plays while it downloads).

The simulator (:mod:`studio.sim.execute`) records with OpenCV's ``mp4v`` (MPEG-4 Part 2), which Chromium's
``<video>`` refuses; :func:`to_browser_mp4` re-encodes such a file with PyAV (FFmpeg's libraries in-process,
no ``ffmpeg`` binary needed). :class:`H264Writer` writes frames directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from studio.exports.formats import ExportError

CODEC = "libx264"
PIX_FMT = "yuv420p"
CRF = 20   # visually lossless for rendered scenes (size against mp4v: docs/interop.md)


def even_size(width: int, height: int) -> tuple[int, int]:
    """(width, height) rounded down to even numbers (yuv420p halves both for the colour planes)."""
    return max(2, int(width) // 2 * 2), max(2, int(height) // 2 * 2)


class H264Writer:
    """Write RGB uint8 (H, W, 3) frames to an H.264 mp4 at ``fps``; frames are cropped to even sizes."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int, crf: int = CRF):
        import av

        self.width, self.height = even_size(width, height)
        self._c = av.open(str(path), "w", format="mp4", options={"movflags": "+faststart"})
        rate = Fraction(float(fps)).limit_denominator(1001)
        self._s: Any = self._c.add_stream(CODEC, rate=rate, options={"crf": str(crf), "preset": "veryfast"})
        self._s.width, self._s.height, self._s.pix_fmt = self.width, self.height, PIX_FMT
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one RGB uint8 frame (at least ``width`` x ``height``; cropped to it)."""
        import av

        img = np.ascontiguousarray(np.asarray(rgb, np.uint8)[: self.height, : self.width, :3])
        if img.shape[:2] != (self.height, self.width):
            raise ExportError(f"video frame is {img.shape[1]}x{img.shape[0]}, the video {self.width}x{self.height}")
        for p in self._s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
            self._c.mux(p)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and close the file."""
        for p in self._s.encode():
            self._c.mux(p)
        self._c.close()

    def __enter__(self) -> "H264Writer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def to_browser_mp4(src: str | Path, dst: str | Path) -> int:
    """Re-encode the video ``src`` (any codec FFmpeg decodes) as H.264 yuv420p into ``dst``, same frame rate;
    returns the number of frames."""
    import av

    try:
        with av.open(str(src)) as c:
            s = c.streams.video[0]
            fps = float(s.average_rate or s.guessed_rate or 30)
            w = None
            for frame in c.decode(s):
                if w is None:
                    w = H264Writer(dst, fps, frame.width, frame.height)
                w.write(frame.to_ndarray(format="rgb24"))
    except av.error.FFmpegError as e:
        raise ExportError(f"{src}: the video cannot be re-encoded ({e}); simulate again") from None
    if w is None:
        raise ExportError(f"{src}: the video has no frames; simulate again")
    w.close()
    return w.frames


@dataclass(frozen=True)
class VideoInfo:
    """What a video file holds: codec name (FFmpeg's), pixel format, size in pixels, frames, frames per second."""

    codec: str
    pix_fmt: str
    width: int
    height: int
    frames: int
    fps: float


def probe(path: str | Path) -> VideoInfo:
    """The first video stream of ``path`` as FFmpeg (PyAV) reads it; frames are counted by decoding."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        n = sum(1 for _ in c.decode(s))
        return VideoInfo(s.codec_context.name, str(s.codec_context.pix_fmt), s.codec_context.width,
                         s.codec_context.height, n, float(s.average_rate or 0))
