"""Opening recordings: ROS 1 bags, ROS 2 bag folders and MCAP files (``rosbags``' AnyReader; Foxglove protobuf
MCAPs through :mod:`studio.io.recordings.mcap_foxglove`), reading their messages, and describing each image
and CameraInfo topic by its first message. Every reader failure becomes a :class:`RecordingError` naming the
file and the repair."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from studio.errors import RecordingError, SettingsError
from studio.io.recordings.decode import (
    _LAYOUT,
    CAMERA_INFO,
    COMPRESSED,
    IMAGE,
    _compressed_kind,
    decode_color,
    decode_depth,
)
from studio.io.recordings.timing import stamp_ns
from studio.io.recordings.topics import Stream

def _repair_hint(src: Path) -> str:
    """How to repair an interrupted recording of ``src``'s kind."""
    if src.suffix.lower() == ".bag":
        return "if the recording was interrupted, reindex it with 'rosbag reindex' (ROS 1)"
    if src.suffix.lower() == ".mcap":
        return "if the recording was interrupted, repair it with 'mcap recover'"
    return "if the recording was interrupted, run 'ros2 bag reindex' on the folder"



def _source(recording: str | Path) -> Path:
    """Check that ``recording`` looks like a ROS 1 bag, ROS 2 bag folder or MCAP/db3 file; return the path to open."""
    p = Path(recording).expanduser()
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder; give a .bag file, a ROS 2 bag folder or a .mcap file")
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return p
        inside = sorted(x.name for x in p.iterdir() if x.suffix in (".mcap", ".db3", ".bag"))
        hint = f"; it holds {', '.join(inside)}: pass that file directly" if inside else ""
        raise RecordingError(f"{p}: a folder without metadata.yaml is not a ROS 2 bag{hint} (or run 'ros2 bag reindex'), "
                             "and without rgb.txt and depth.txt it is not a TUM RGB-D folder")
    with p.open("rb") as f:
        head = f.read(16)
    suffix = p.suffix.lower()
    if suffix == ".bag" or head.startswith(b"#ROSBAG"):
        if head.startswith(b"#ROSBAG V1.2"):
            raise RecordingError(f"{p}: ROS bag format 1.2 is too old; migrate it with 'rosbag fix' (ROS 1)")
        if not head.startswith(b"#ROSBAG V2.0"):
            raise RecordingError(f"{p}: not a ROS 1 bag (no '#ROSBAG V2.0' header); the file is corrupt or of another kind")
        if suffix != ".bag":
            raise RecordingError(f"{p}: is a ROS 1 bag; rename it to end in .bag")
        return p
    if suffix == ".mcap" or head.startswith(b"\x89MCAP"):
        if not head.startswith(b"\x89MCAP0\r\n"):
            raise RecordingError(f"{p}: not an MCAP file (bad magic bytes); the file is corrupt or of another kind")
        if suffix != ".mcap":
            raise RecordingError(f"{p}: is an MCAP file; rename it to end in .mcap")
        return p
    if suffix == ".db3":
        return p
    raise RecordingError(f"{p}: not a recording; expected a ROS 1 .bag, a ROS 2 bag folder (with metadata.yaml) or a .mcap file")


@contextmanager
def _reading(src: Path) -> Iterator[None]:
    """Turn any failure of the bag reader (corrupt, truncated, unsupported data) into a RecordingError."""
    try:
        yield
    except (RecordingError, SettingsError):
        raise
    except Exception as e:  # the reader's failures on corrupt input are not one family of exceptions
        text = " ".join(str(a) for a in e.args) or type(e).__name__
        raise RecordingError(f"{src}: cannot be read ({text}); the recording is corrupt, truncated or unsupported; "
                             f"{_repair_hint(src)}") from None


def _open_reader(src: Path):
    """An open reader on ``src``: :class:`AnyReader` (types from the bag, ROS 2 Humble types as fallback), or
    :class:`~studio.io.recordings.mcap_foxglove.McapReader` for an MCAP with non-ROS (e.g. Foxglove protobuf)
    schemas."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from studio.io.recordings.mcap_foxglove import McapReader, needs_mcap_reader

    with _reading(src):
        if src.is_file() and src.suffix.lower() == ".mcap" and needs_mcap_reader(src):
            return McapReader(src)
        reader = AnyReader([src], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    return reader


def _messages(reader: Any, src: Path, connections: Sequence[Any]) -> Iterator[tuple[Any, int, Any]]:
    """(connection, log time ns, deserialized message) in log-time order; reader failures become RecordingError."""
    it = reader.messages(connections=list(connections))
    while True:
        with _reading(src):
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            msg = reader.deserialize(raw, conn.msgtype)
        yield conn, t, msg


def _describe_first(topic: str, msgtype: str, msg: Any, count: int, connections: tuple) -> Stream:
    """A :class:`Stream` from the first message of an image or CameraInfo topic."""
    frame_id = str(getattr(msg.header, "frame_id", ""))
    if msgtype == CAMERA_INFO:
        return Stream(topic, msgtype, "info", str(getattr(msg, "distortion_model", "")), int(msg.width),
                      int(msg.height), frame_id, count, connections, msg)
    if msgtype == COMPRESSED:
        kind = _compressed_kind(msg.format)
        try:
            img = decode_depth(msg, msgtype)[0] if kind == "depth" else decode_color(msg, msgtype)
            h, w = img.shape[:2]
        except ValueError:
            kind, w, h = "unsupported", 0, 0
        return Stream(topic, msgtype, kind, str(msg.format), w, h, frame_id, count, connections, msg)
    enc = str(msg.encoding)
    kind = _LAYOUT.get(enc.lower(), (None, 0, "unsupported"))[2]
    return Stream(topic, msgtype, kind, enc, int(msg.width), int(msg.height), frame_id, count, connections, msg)


def _probe(reader: Any, src: Path) -> dict[str, Stream]:
    """Every Image / CompressedImage / CameraInfo topic with messages, described by its first message."""
    streams: dict[str, Stream] = {}
    with _reading(src):
        topics = dict(reader.topics)
    for topic, tinfo in sorted(topics.items()):
        if tinfo.msgtype not in (IMAGE, COMPRESSED, CAMERA_INFO) or not tinfo.msgcount:
            continue
        conns = tuple(tinfo.connections)
        first = next(_messages(reader, src, conns), None)
        if first is not None:
            streams[topic] = _describe_first(topic, tinfo.msgtype, first[2], int(tinfo.msgcount), conns)
    return streams


def _other_topics(reader: Any) -> str:
    return ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"


def _read_times(reader: Any, src: Path, streams: Sequence[Stream]) -> tuple[dict[str, np.ndarray], str]:
    """Per-topic timestamps (ns) in message order: header stamps, or log times when any header stamp is 0."""
    header: dict[str, list[int]] = {s.topic: [] for s in streams}
    log: dict[str, list[int]] = {s.topic: [] for s in streams}
    conns = [c for s in streams for c in s.connections]
    for conn, t, msg in _messages(reader, src, conns):
        header[conn.topic].append(stamp_ns(msg.header))
        log[conn.topic].append(int(t))
    if all(v and min(v) > 0 for v in header.values()):
        return {k: np.asarray(v, np.int64) for k, v in header.items()}, "header"
    return {k: np.asarray(v, np.int64) for k, v in log.items()}, "log"


