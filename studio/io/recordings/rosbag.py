"""Import of a ROS recording (ROS 1 bag, ROS 2 bag folder, MCAP file with ROS 2 or Foxglove schemas) into a
bundle (see :mod:`studio.io.bundle`), written with :class:`BundleWriter`:

* colour -> ``color/000000.png`` RGB, lossless;
* depth -> ``depth/000000.png`` uint16. 16UC1 / mono16 are kept as stored (millimetres, ``depth_scale`` 0.001 m
  per unit, or the RealSense depth-units option when the bag has one, ``Depth_Units`` or pre-2019
  ``Depth Units``); 32FC1 (metres, NaN = no reading) becomes millimetres, 0 = no reading;
* depth in its own camera (another CameraInfo: other intrinsics or size) is registered to the colour camera with
  the recorded extrinsics (:mod:`studio.io.recordings.realsense`), and the report says so; without extrinsics
  the import refuses, saying why and what to record;
* ``K`` from the colour CameraInfo ``k`` (3x3, pixels), ``distortion`` from ``d`` for OpenCV's models;
* ``fps`` from the median spacing of the colour header timestamps.

Each colour frame is paired with the depth frame whose header timestamp is nearest (one-to-one); colour frames
without a depth frame within ``max_pair_dt`` seconds are dropped and counted. Timestamps are integer ns.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from studio.errors import RecordingError, SettingsError
from studio.io.bundle import BundleMeta, BundleWriter
from studio.io.recordings.decode import decode_color, decode_depth, intrinsics
from studio.io.recordings.output import DEFAULT_T_WORLD_CAMERA, ImportReport, _check_pose, _destination, _ms
from studio.io.recordings.reader import _messages, _open_reader, _other_topics, _probe, _read_times, _source
from studio.io.recordings.realsense import Registration, read_depth_units, read_extrinsics, register_depth
from studio.io.recordings.timing import estimate_fps, pair_frames
from studio.io.recordings.topics import Stream, choose_depth_info, choose_topics


def import_recording(recording: str | Path, out: str | Path, color_topic: str | None = None,
                     depth_topic: str | None = None, info_topic: str | None = None,
                     on_frame: Callable[[], Any] | None = None, object_prompt: str = "object",
                     T_world_camera: np.ndarray | None = None, max_pair_dt: float | None = None,
                     frame_cache: bool = False, depth_info_topic: str | None = None) -> ImportReport:
    """Convert a ROS 1 bag, ROS 2 bag folder, MCAP file or TUM RGB-D folder into a bundle at ``out`` (atomically).

    Topics left as None are chosen automatically when unambiguous (see :func:`choose_topics`).
    ``depth_info_topic``: the depth camera's CameraInfo when depth is not registered to colour (default: by the
    depth topic's namespace and frame_id). ``T_world_camera``: camera optical frame -> world (z up), metres;
    default :data:`DEFAULT_T_WORLD_CAMERA`. ``max_pair_dt``: seconds a depth frame may be away from its colour
    frame (default half the colour frame period; TUM: 0.02 s). ``on_frame()`` is called once per written frame.
    ``frame_cache``: also write the bundle's decoded-frame cache from the decoded frames (ingest: the
    first extraction then reads no PNG; :class:`studio.io.bundle.BundleWriter`).
    Raises :class:`RecordingError` with the reason and the fix when the recording cannot be converted.
    """
    from studio.io.recordings.tum import import_tum, is_tum_folder

    if max_pair_dt is not None and not (max_pair_dt > 0 and np.isfinite(max_pair_dt)):
        raise SettingsError(f"max_pair_dt must be > 0 seconds, got {max_pair_dt}; pass --max-pair-dt S with S > 0")
    prompt = str(object_prompt or "").strip()
    if not prompt:
        raise SettingsError("object_prompt must be a non-empty text such as \"green stuffed toy\"")
    pose = _check_pose(T_world_camera)
    if is_tum_folder(recording):
        return import_tum(recording, out, on_frame=on_frame, object_prompt=prompt, T_world_camera=pose,
                          max_pair_dt=max_pair_dt, frame_cache=frame_cache)
    src = _source(recording)
    dst = _destination(out, src)
    reader = _open_reader(src)
    try:
        return _convert(reader, src, dst, (color_topic, depth_topic, info_topic, depth_info_topic), on_frame, prompt,
                        pose, max_pair_dt, frame_cache)
    finally:
        try:
            reader.close()
        except Exception:  # closing a reader of a corrupt file may fail again; nothing is left to report
            pass


def _colour_intrinsics(info: Stream, color: Stream, msgs: list[str]) -> tuple[np.ndarray, list[float] | None]:
    K, dist, note = intrinsics(info.first)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RecordingError(f"camera info {info.topic}: K is not set (fx={K[0, 0]}, fy={K[1, 1]}); the camera was "
                             "not calibrated when recording; write meta.json's K by hand")
    if info.width and info.height and (info.width, info.height) != (color.width, color.height):
        raise RecordingError(
            f"camera info {info.topic} is for {info.width}x{info.height} images but colour {color.topic} is "
            f"{color.width}x{color.height}; pass the colour camera's CameraInfo with --info-topic"
        )
    if note:
        msgs.append(note)
    if info.frame_id and color.frame_id and info.frame_id != color.frame_id:
        msgs.append(f"camera info frame_id {info.frame_id!r} differs from the colour frame_id {color.frame_id!r}")
    return K, dist


def _depth_scale(reader: Any, src: Path, depth: Stream, msgs: list[str]) -> float:
    if depth.encoding.lower().startswith("32fc1"):
        msgs.append("depth 32FC1 (metres) converted to uint16 millimetres (depth_scale 0.001); NaN -> 0 = no reading")
        return 0.001
    found = read_depth_units(reader, src, depth.topic)
    if found is not None:
        msgs.append(f"depth units {found[0]:g} m per unit, from the RealSense option {found[1]}")
        return found[0]
    msgs.append(f"depth {depth.encoding} taken as millimetres (depth_scale 0.001)")
    return 0.001


def _registration(reader: Any, src: Path, color: Stream, depth: Stream, dinfo: Stream | None, K: np.ndarray,
                  dist: list[float] | None, depth_scale: float, msgs: list[str]) -> Registration | None:
    """None when depth is aligned to colour pixel for pixel; the registration when it is in its own camera;
    raises when it is in its own camera and the recording does not say where that camera is."""
    same_size = (depth.width, depth.height) == (color.width, color.height)
    Kd, dist_d, _note = intrinsics(dinfo.first) if dinfo is not None else (np.zeros((3, 3)), None, None)
    own_camera = dinfo is not None and Kd[0, 0] > 0 and (
        (dinfo.width, dinfo.height) != (color.width, color.height) or not np.allclose(Kd, K, rtol=1e-3, atol=0.5))
    if dinfo is None or not own_camera:
        if not same_size:
            raise RecordingError(
                f"{src}: depth {depth.topic} is {depth.width}x{depth.height} but colour {color.topic} is "
                f"{color.width}x{color.height} and no CameraInfo of the depth camera says how to register it: record "
                "the aligned stream (RealSense: align_depth.enable:=true -> /camera/aligned_depth_to_color/image_raw) "
                "or record the depth camera_info too (then pass it with --depth-info-topic)")
        if depth.frame_id and color.frame_id and depth.frame_id != color.frame_id:
            msgs.append(f"depth frame_id {depth.frame_id!r} differs from colour's {color.frame_id!r}, but its "
                        + (f"CameraInfo {dinfo.topic} equals the colour one" if dinfo else "size equals colour's")
                        + ": depth is taken as aligned to colour pixel for pixel")
        return None
    ext = read_extrinsics(reader, src, color.topic, color.frame_id, depth.topic, depth.frame_id)
    if ext is None:
        raise RecordingError(
            f"{src}: depth {depth.topic} is in its own camera ({dinfo.topic}: fx {Kd[0, 0]:.1f}, {dinfo.width}x"
            f"{dinfo.height}; colour fx {K[0, 0]:.1f}, {color.width}x{color.height}) and the recording holds no "
            f"extrinsics between the cameras (no RealSense .../tf/N topics, no /tf_static from {depth.frame_id!r} to "
            f"{color.frame_id!r}), so depth cannot be registered to colour; record with the extrinsics (/tf_static) or "
            "record the aligned stream (realsense2_camera align_depth.enable:=true)")
    reg = Registration(Kd, (dinfo.width, dinfo.height), dist_d, K, (color.width, color.height), dist, ext[0],
                       depth_scale, ext[1])
    msgs.append(reg.describe(depth.topic, dinfo.topic))
    return reg


def _pairs(times: dict[str, np.ndarray], color: Stream, depth: Stream | None, fps: float, max_pair_dt: float | None,
           msgs: list[str]) -> tuple[list[tuple[int, int | None]], int]:
    ct = times[color.topic]
    if depth is None:
        return [(int(i), None) for i in np.argsort(ct, kind="stable")], 0
    dt_ns = times[depth.topic]
    max_dt = int(round((max_pair_dt if max_pair_dt is not None else 0.5 / fps) * 1e9))
    pairs: list[tuple[int, int | None]] = list(pair_frames(ct, dt_ns, max_dt))
    if not pairs:
        raise RecordingError(
            f"no colour frame of {color.topic} has a depth frame of {depth.topic} within {_ms(max_dt)}; the "
            f"streams cover {(ct.min() - ct[0]) / 1e9:.3f}..{(ct.max() - ct[0]) / 1e9:.3f} s and "
            f"{(dt_ns.min() - ct[0]) / 1e9:.3f}..{(dt_ns.max() - ct[0]) / 1e9:.3f} s; check the clocks or "
            "raise max_pair_dt (studio import --max-pair-dt S)"
        )
    gaps = np.abs(np.array([ct[c] - dt_ns[d] for c, d in pairs], dtype=np.float64))
    dropped = len(ct) - len(pairs)
    msgs.append(f"paired {len(pairs)} colour frames with depth by timestamp (median offset "
                f"{_ms(float(np.median(gaps)))}, max {_ms(float(gaps.max()))})")
    if dropped:
        msgs.append(f"dropped {dropped} of {len(ct)} colour frames with no depth frame within {_ms(max_dt)} "
                    "(--max-pair-dt)")
    if len(dt_ns) > len(pairs):
        msgs.append(f"{len(dt_ns) - len(pairs)} depth frames were not used")
    return pairs, dropped


def _convert(reader: Any, src: Path, dst: Path, topics: tuple, on_frame: Callable[[], Any] | None, prompt: str,
             pose: np.ndarray | None, max_pair_dt: float | None, frame_cache: bool = False) -> ImportReport:
    """The body of :func:`import_recording` on an open reader. ``topics``: the given (colour, depth, colour
    CameraInfo, depth CameraInfo) topics or None each."""
    streams = _probe(reader, src)
    if not any(s.kind != "info" for s in streams.values()):
        raise RecordingError(f"{src}: no sensor_msgs/Image or CompressedImage messages; topics: {_other_topics(reader)}")
    try:   # every refusal names the file
        choice = choose_topics(streams, *topics[:3])
        color, depth, info = choice.color, choice.depth, choice.info
        msgs = list(choice.messages)
        K, dist = _colour_intrinsics(info, color, msgs)
        depth_scale, reg = 0.001, None
        if depth is not None:
            depth_scale = _depth_scale(reader, src, depth, msgs)
            dinfo = choose_depth_info(streams, depth, info, topics[3], msgs)
            reg = _registration(reader, src, color, depth, dinfo, K, dist, depth_scale, msgs)
    except RecordingError as e:
        text = str(e)
        raise RecordingError(text if text.startswith(str(src)) else f"{src}: {text}") from None

    times, clock = _read_times(reader, src, [s for s in (color, depth) if s is not None])
    if clock == "log":
        msgs.append("some header stamps are 0: frames were timed and paired by recording (log) time instead")
    fps = estimate_fps(times[color.topic])
    if fps is None:
        fps = 30.0
        msgs.append("fewer than two distinct colour timestamps: fps set to 30; correct it in meta.json")
    else:
        msgs.append(f"fps {fps:.3f} from the median colour timestamp spacing")
    pairs, dropped = _pairs(times, color, depth, fps, max_pair_dt, msgs)

    if pose is None:
        msgs.append("T_world_camera is unknown: set to a default guess (camera 0.6 m up, looking 45 deg down at the "
                    "origin); set the real camera pose in meta.json or in the studio")
    meta = BundleMeta(
        fps=float(fps), width=color.width, height=color.height, K=K, depth_scale=depth_scale,
        T_world_camera=pose if pose is not None else DEFAULT_T_WORLD_CAMERA, object_prompt=prompt, distortion=dist,
        extra={"source": {"recording": src.name, "color_topic": color.topic,
                          "depth_topic": depth.topic if depth is not None else None,
                          "info_topic": info.topic, "clock": clock,
                          "depth_registered_to_color": reg is not None}},
    )
    with BundleWriter(dst, meta, frame_cache=frame_cache) as writer:
        written, bad, lost = _write_frames(reader, src, color, depth, pairs, writer, on_frame, reg)
        if written == 0:
            raise RecordingError(f"none of the {len(pairs)} frames could be decoded ({color.describe()}"
                                 + (f", {depth.describe()}" if depth else "") + ")")
        path = writer.close()
    if bad:
        msgs.append(f"dropped {bad} frames that could not be decoded or changed size")
    if lost:
        msgs.append(f"{lost} depth pixels beyond 65.535 m were set to 0 (no reading)")
    return ImportReport(path=path, frames=written, messages=msgs, color_topic=color.topic,
                        depth_topic=depth.topic if depth is not None else None, info_topic=info.topic,
                        fps=float(fps), dropped=dropped + bad)


_FAILED = object()


def _depth_frame(msg: Any, msgtype: str, shape: tuple[int, int], reg: Registration | None) -> tuple[Any, int]:
    """(uint16 depth in the colour camera's pixels, or _FAILED; pixels lost to the uint16 range)."""
    try:
        dimg, n_lost = decode_depth(msg, msgtype)
    except ValueError:
        return _FAILED, 0
    if reg is not None and dimg.shape == (reg.depth_size[1], reg.depth_size[0]):
        dimg = register_depth(dimg, reg)
    return (dimg if dimg.shape == shape else _FAILED), n_lost


def _write_frames(reader: Any, src: Path, color: Stream, depth: Stream | None, pairs: list[tuple[int, int | None]],
                  writer: BundleWriter, on_frame: Callable[[], Any] | None,
                  reg: Registration | None = None) -> tuple[int, int, int]:
    """Decode the paired messages in one pass (depth registered to colour by ``reg`` when given) and write them
    in colour-time order.

    Returns (frames written, frames dropped as undecodable or of another size, depth pixels lost to range).
    """
    order = {c: k for k, (c, _) in enumerate(pairs)}
    want_depth = {d for _, d in pairs if d is not None}
    cbuf: dict[int, Any] = {}
    dbuf: dict[int, Any] = {}
    counters = {color.topic: 0, **({depth.topic: 0} if depth is not None else {})}
    shape = (color.height, color.width)
    written = bad = lost = 0
    k = 0
    conns = list(color.connections) + (list(depth.connections) if depth is not None else [])
    for conn, _t, msg in _messages(reader, src, conns):
        idx = counters[conn.topic]
        counters[conn.topic] += 1
        if conn.topic == color.topic:
            if idx not in order:
                continue
            try:
                img = decode_color(msg, color.msgtype)
                cbuf[idx] = img if img.shape[:2] == shape else _FAILED
            except ValueError:
                cbuf[idx] = _FAILED
        else:
            if idx not in want_depth:
                continue
            dbuf[idx], n_lost = _depth_frame(msg, depth.msgtype, shape, reg)
            lost += n_lost
        while k < len(pairs):
            c, d = pairs[k]
            if c not in cbuf or (d is not None and d not in dbuf):
                break
            img = cbuf.pop(c)
            dimg = dbuf.pop(d) if d is not None else None
            k += 1
            if img is _FAILED or dimg is _FAILED:
                bad += 1
                continue
            writer.add(img, dimg)
            written += 1
            if on_frame is not None:
                on_frame()
    bad += len(pairs) - k
    return written, bad, lost

