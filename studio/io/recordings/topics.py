"""Which topics of a recording are the colour, depth and CameraInfo streams: explicit topics win, otherwise only
unambiguous picks; an ambiguity names the candidates and the flag that settles it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from studio.errors import RecordingError
from studio.io.recordings.decode import COLOR_SUPPORTED, COMPRESSED, IMAGE, SUPPORTED

@dataclass(frozen=True)
class Stream:
    """One image or CameraInfo topic, described by its first message.

    kind: "color", "gray", "depth", "info" or "unsupported". encoding: Image encoding or CompressedImage
    format. width/height: pixels (0 when unknown). count: messages on the topic.
    """

    topic: str
    msgtype: str
    kind: str
    encoding: str
    width: int
    height: int
    frame_id: str
    count: int
    connections: tuple = field(default=(), compare=False, repr=False)
    first: Any = field(default=None, compare=False, repr=False)

    def describe(self) -> str:
        """``/topic (rgb8, 640x480, 300 msgs)``."""
        what = "CameraInfo" if self.kind == "info" else (self.encoding or "?")
        if self.msgtype == COMPRESSED:
            what = f"compressed {what}"
        size = f", {self.width}x{self.height}" if self.width else ""
        return f"{self.topic} ({what}{size}, {self.count} msgs)"


@dataclass(frozen=True)
class TopicChoice:
    """The topics to convert and the reasons, one line each."""

    color: Stream
    depth: Stream | None
    info: Stream
    messages: tuple[str, ...]



def _namespace_score(a: str, b: str) -> int:
    """Number of leading path segments the namespaces (parent paths) of topics ``a`` and ``b`` share."""
    pa = [s for s in a.split("/") if s][:-1]
    pb = [s for s in b.split("/") if s][:-1]
    n = 0
    for x, y in zip(pa, pb, strict=False):
        if x != y:
            break
        n += 1
    return n


def _narrow(cands: list[Stream], tests: Sequence[tuple[str, Callable[[Stream], bool]]]) -> tuple[list[Stream], str]:
    """Apply tie-breakers in order while several candidates remain; keep a test only if it leaves >= 1."""
    why = ""
    for reason, ok in tests:
        if len(cands) <= 1:
            break
        kept = [s for s in cands if ok(s)]
        if kept and len(kept) < len(cands):
            cands, why = kept, reason
    return cands, why


def _listing(streams: Sequence[Stream]) -> str:
    return ", ".join(s.describe() for s in streams)


def _auto_color(images: list[Stream], msgs: list[str]) -> Stream:
    """The colour topic when no ``--color-topic`` is given: the one colour (else greyscale) image topic, a
    raw stream winning over its compressed copy; the reason added to ``msgs``. A :class:`RecordingError`
    naming the candidates and the flag when there is none or more than one."""
    cands = [s for s in images if s.kind == "color"] or [s for s in images if s.kind == "gray"]
    if not cands:
        others = _listing(images) or "none"
        raise RecordingError(
            f"no colour image topic ({COLOR_SUPPORTED}) in the recording; image topics: {others}"
        )
    raw_topics = {s.topic for s in cands if s.msgtype == IMAGE}
    dedup = [s for s in cands if not (s.msgtype == COMPRESSED and s.topic.rsplit("/", 1)[0] in raw_topics)]
    reason = "the only colour image topic"
    if len(dedup) < len(cands):
        cands, reason = dedup, "the raw stream, not its compressed copy"
    if len(cands) > 1:
        raise RecordingError(
            f"several colour image topics: {_listing(cands)}; choose one with --color-topic TOPIC"
        )
    color = cands[0]
    if color.kind == "gray":
        reason = "the only image topic, greyscale (written as grey RGB)"
    msgs.append(f"colour topic: {color.describe()}, chosen automatically ({reason})")
    return color


def choose_topics(streams: dict[str, Stream], color_topic: str | None = None, depth_topic: str | None = None,
                  info_topic: str | None = None) -> TopicChoice:
    """Choose the colour, depth and CameraInfo topics; explicit topics win, otherwise only unambiguous picks.

    Colour: colour-encoded or compressed topics, else mono8. Depth: 16UC1/mono16/32FC1/compressedDepth,
    narrowed to the colour size, then the colour frame_id, then names containing "aligned".
    CameraInfo: narrowed to the colour namespace, frame_id and size. Raises :class:`RecordingError`
    naming the candidates and the flag when a choice is ambiguous or impossible.
    """
    msgs: list[str] = []
    images = [s for s in streams.values() if s.kind in ("color", "gray", "depth", "unsupported")]
    infos = [s for s in streams.values() if s.kind == "info"]

    def given(topic: str, flag: str, kinds: tuple[str, ...], what: str) -> Stream:
        s = streams.get(topic)
        if s is None:
            have = _listing(images + infos) or "none"
            raise RecordingError(f"{flag} {topic}: no such image or CameraInfo topic in the recording; topics: {have}")
        if s.kind not in kinds:
            raise RecordingError(f"{flag} {topic}: is {s.describe()}, not {what} (supported: {SUPPORTED})")
        return s

    # colour
    if color_topic is not None:
        color = given(color_topic, "--color-topic", ("color", "gray"), "a colour image topic")
        msgs.append(f"colour topic: {color.describe()} (given)")
    else:
        color = _auto_color(images, msgs)

    # depth
    depth: Stream | None
    if depth_topic is not None:
        depth = given(depth_topic, "--depth-topic", ("depth",), "a depth image topic (16UC1 or 32FC1)")
        if depth.topic == color.topic:
            raise RecordingError(f"--depth-topic {depth.topic} is the colour topic too; give a depth topic")
        msgs.append(f"depth topic: {depth.describe()} (given)")
    else:
        cands = [s for s in images if s.kind == "depth"]
        if not cands:
            depth = None
            msgs.append("no depth topic (16UC1/32FC1) in the recording: writing a colour-only bundle "
                        "(the studio will not be able to measure 3D positions from it)")
        else:
            cands, why = _narrow(cands, [
                ("the same size as the colour images", lambda s: (s.width, s.height) == (color.width, color.height)),
                ("the colour frame_id", lambda s: bool(color.frame_id) and s.frame_id == color.frame_id),
                ("aligned to colour", lambda s: "aligned" in s.topic.lower()),
            ])
            if len(cands) > 1:
                raise RecordingError(
                    f"several depth image topics: {_listing(cands)}; choose one with --depth-topic TOPIC"
                )
            depth = cands[0]
            reason = f"the only depth topic with {why}" if why else "the only depth image topic"
            msgs.append(f"depth topic: {depth.describe()}, chosen automatically ({reason})")

    # camera info
    if info_topic is not None:
        info = given(info_topic, "--info-topic", ("info",), "a sensor_msgs/CameraInfo topic")
        msgs.append(f"camera info topic: {info.describe()} (given)")
    else:
        if not infos:
            raise RecordingError(
                "no sensor_msgs/CameraInfo topic in the recording, so the colour intrinsics K are unknown; "
                "record the camera_info topic with the images (e.g. /camera/color/camera_info), or write "
                "the bundle's meta.json by hand with K from the camera's calibration"
            )
        best = max(_namespace_score(s.topic, color.topic) for s in infos)
        cands, why = _narrow(infos, [
            ("in the colour topic's namespace", lambda s: _namespace_score(s.topic, color.topic) == best),
            ("with the colour frame_id", lambda s: bool(color.frame_id) and s.frame_id == color.frame_id),
            ("with the colour image size", lambda s: (s.width, s.height) == (color.width, color.height)),
        ])
        if len(cands) > 1:
            raise RecordingError(
                f"several CameraInfo topics could describe the colour camera {color.topic}: {_listing(cands)}; "
                "choose one with --info-topic TOPIC"
            )
        info = cands[0]
        reason = f"the CameraInfo topic {why}" if why else "the only CameraInfo topic"
        msgs.append(f"camera info topic: {info.describe()}, chosen automatically ({reason})")
    return TopicChoice(color, depth, info, tuple(msgs))




def choose_depth_info(streams: dict[str, Stream], depth: Stream, color_info: Stream, depth_info_topic: str | None,
                      msgs: list[str]) -> Stream | None:
    """The depth camera's CameraInfo: ``depth_info_topic`` when given; else the CameraInfo (other than the colour
    one) with the depth frame_id, else beside the depth topic (same folder, or the RealSense SDK's
    ``.../Depth_0/info/camera_info``); None when there is none (depth is then taken as registered to colour if it
    has the colour size)."""
    infos = [s for s in streams.values() if s.kind == "info" and s.topic != color_info.topic]
    if depth_info_topic is not None:
        s = streams.get(depth_info_topic)
        if s is None or s.kind != "info":
            raise RecordingError(f"--depth-info-topic {depth_info_topic}: no such CameraInfo topic in the recording; "
                                 f"CameraInfo topics: {_listing([x for x in streams.values() if x.kind == 'info'])}")
        msgs.append(f"depth camera info topic: {s.describe()} (given)")
        return s
    if not infos:
        return None
    def sibling(s: Stream) -> bool:   # /camera/depth/{image_rect_raw,camera_info}; SDK .../Depth_0/{image/data,info/camera_info}
        if s.topic.rsplit("/", 1)[0] == depth.topic.rsplit("/", 1)[0]:
            return True
        return depth.topic.endswith("/image/data") and s.topic == depth.topic[: -len("/image/data")] + "/info/camera_info"

    same_frame = [s for s in infos if depth.frame_id and s.frame_id == depth.frame_id]
    cands = same_frame or [s for s in infos if sibling(s)]
    cands, _why = _narrow(cands, [
        ("in the depth topic's folder", sibling),
        ("with the depth image size", lambda s: (s.width, s.height) == (depth.width, depth.height)),
    ])
    if len(cands) != 1:
        if len(cands) > 1:
            msgs.append(f"several CameraInfo topics could describe the depth camera ({_listing(cands)}); none used: "
                        "pass one with --depth-info-topic if depth is not registered to colour")
        return None
    msgs.append(f"depth camera info topic: {cands[0].describe()}, chosen automatically (its frame_id or folder)")
    return cands[0]
