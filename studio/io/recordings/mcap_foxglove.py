"""MCAP files written with Foxglove's own protobuf schemas (``foxglove.RawImage``, ``foxglove.CompressedImage``,
``foxglove.CameraCalibration``), as Foxglove's SDKs and many non-ROS recorders write them; ``rosbags`` reads
only ROS schemas and would call such a file corrupt.

:class:`McapReader` reads an MCAP with the ``mcap`` library's reader and decoders (``mcap-protobuf-support`` for
protobuf channels, ``mcap-ros2-support`` for ``ros2msg`` channels) and offers the small part of ``rosbags``'
``AnyReader`` interface the import uses (``topics``, ``messages``, ``deserialize``, ``close``). Each message is
presented with the ROS field names (``header.stamp.sec/nanosec``, ``header.frame_id``, ``encoding``, ``step``,
``data``, ``format``, ``k``, ``d``, ``distortion_model``) under the matching ROS type name, so the same decoding
and checks apply. Foxglove's ``timestamp`` becomes the header stamp.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace as NS
from typing import Any

import numpy as np

from studio.io.recordings.decode import _LAYOUT, CAMERA_INFO, COMPRESSED, IMAGE

#: Foxglove schema name -> the ROS type it stands in for
FOXGLOVE_TYPES = {"foxglove.RawImage": IMAGE, "foxglove.CompressedImage": COMPRESSED,
                  "foxglove.CameraCalibration": CAMERA_INFO}
_ROS_TYPES = {IMAGE, COMPRESSED, CAMERA_INFO, "sensor_msgs/Image", "sensor_msgs/CompressedImage",
              "sensor_msgs/CameraInfo"}


def needs_mcap_reader(path: Path) -> bool:
    """True when the MCAP file has a channel with a schema that is not a ROS message definition (protobuf,
    flatbuffers, JSON schema): ``rosbags`` cannot read it."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        return False
    return any(s.encoding not in ("ros2msg", "ros2idl", "ros1msg") for s in summary.schemas.values())


@dataclass(frozen=True)
class Connection:
    """One MCAP channel: topic, the ROS type name it is read as, the channel id."""

    topic: str
    msgtype: str
    channel_id: int


@dataclass(frozen=True)
class TopicInfo:
    """``rosbags``' TopicInfo subset: type, message count, connections."""

    msgtype: str
    msgcount: int
    connections: tuple[Connection, ...]


def _bytes(x: Any) -> np.ndarray:
    return np.frombuffer(bytes(x), np.uint8)


def _header(stamp_sec: int, stamp_nsec: int, frame_id: str) -> NS:
    return NS(stamp=NS(sec=int(stamp_sec), nanosec=int(stamp_nsec)), frame_id=str(frame_id))


def from_foxglove(schema: str, m: Any) -> NS:
    """A decoded Foxglove protobuf message as a ROS-shaped object (see the module docstring)."""
    h = _header(m.timestamp.seconds, m.timestamp.nanos, m.frame_id)
    if schema == "foxglove.RawImage":
        step = int(m.step)
        if step == 0 and str(m.encoding).lower() in _LAYOUT:   # some writers leave step unset: rows unpadded
            dtype, channels, _kind = _LAYOUT[str(m.encoding).lower()]
            step = int(m.width) * channels * np.dtype(dtype).itemsize
        return NS(header=h, height=int(m.height), width=int(m.width), encoding=str(m.encoding), is_bigendian=0,
                  step=step, data=_bytes(m.data))
    if schema == "foxglove.CompressedImage":
        return NS(header=h, format=str(m.format), data=_bytes(m.data))
    return NS(header=h, height=int(m.height), width=int(m.width), distortion_model=str(m.distortion_model),
              d=list(m.D), k=list(m.K), r=list(m.R), p=list(m.P))


def from_ros2(msgtype: str, m: Any) -> NS:
    """A message decoded by ``mcap-ros2-support`` with its byte arrays as numpy (as ``rosbags`` gives them)."""
    st = m.header.stamp
    h = _header(st.sec, st.nanosec, m.header.frame_id)
    if msgtype.endswith("/Image"):
        return NS(header=h, height=m.height, width=m.width, encoding=m.encoding, is_bigendian=m.is_bigendian,
                  step=m.step, data=_bytes(m.data))
    if msgtype.endswith("/CompressedImage"):
        return NS(header=h, format=m.format, data=_bytes(m.data))
    return NS(header=h, height=m.height, width=m.width, distortion_model=m.distortion_model, d=list(m.d),
              k=list(m.k), r=list(m.r), p=list(m.p))


class McapReader:
    """Read image and camera topics of any MCAP (see the module docstring). Other channels are listed in
    ``topics`` under their schema name and never decoded."""

    def __init__(self, path: str | Path):
        from mcap.reader import make_reader

        self.path = Path(path)
        self._f = open(self.path, "rb")
        self._reader = make_reader(self._f)
        summary = self._reader.get_summary()
        if summary is None:
            raise ValueError("the file has no summary section (it was not closed): run 'mcap recover' on it")
        self._schemas = {sid: s for sid, s in summary.schemas.items()}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        self.topics: dict[str, TopicInfo] = {}
        self._schema_of: dict[int, str] = {}
        for cid, ch in summary.channels.items():
            schema = self._schemas.get(ch.schema_id)
            name = schema.name if schema is not None else ""
            msgtype = FOXGLOVE_TYPES.get(name, name.replace("/", "/msg/", 1) if "/msg/" not in name and "/" in name
                                         else name)
            self._schema_of[cid] = name
            conn = Connection(ch.topic, msgtype, cid)
            old = self.topics.get(ch.topic)
            conns = (old.connections if old else ()) + (conn,)
            self.topics[ch.topic] = TopicInfo(msgtype, (old.msgcount if old else 0) + int(counts.get(cid, 0)), conns)

    def open(self) -> None:
        """Nothing to do (opened in the constructor); for ``AnyReader``'s interface."""

    def messages(self, connections: Sequence[Connection]) -> Iterator[tuple[Connection, int, Any]]:
        """(connection, log time ns, decoded message) of ``connections`` in log-time order."""
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        from mcap.reader import make_reader

        by_id = {c.channel_id: c for c in connections}
        self._f.seek(0)
        reader = make_reader(self._f, decoder_factories=[ProtobufDecoders(), Ros2Decoders()])
        topics = sorted({c.topic for c in connections})
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            conn = by_id.get(channel.id)
            if conn is not None:
                yield conn, int(message.log_time), decoded

    def deserialize(self, decoded: Any, msgtype: str) -> NS:
        """The ROS-shaped form of a message from :meth:`messages`."""
        if msgtype in FOXGLOVE_TYPES.values() and hasattr(decoded, "timestamp"):
            name = next(k for k, v in FOXGLOVE_TYPES.items() if v == msgtype)
            return from_foxglove(name, decoded)
        if msgtype in _ROS_TYPES:
            return from_ros2(msgtype, decoded)
        return decoded

    def close(self) -> None:
        """Close the file."""
        self._f.close()
