"""A batch's plans as a LeRobot v3 dataset (``codebase_version`` "v3.0"), written with pyarrow and PyAV.

One episode per demo with a plan; frames at ``fps`` on the plan's clock (t = k / fps, s, from the plan's
start). ``observation.state`` = the planned joint positions (rad) + gripper command (0 open .. 1 closed)
[+ the tongs' opening width (m) at the demonstration frame the robot is following, tongs datasets only];
``action`` = the next frame's commanded joint targets + gripper (the last frame repeats itself). The video
``observation.images.sim`` is the MuJoCo execution of the plan (same clock), H.264 yuv420p. Layout::

    meta/info.json  meta/stats.json  meta/tasks.parquet  meta/episodes/chunk-000/file-000.parquet
    data/chunk-000/file-000.parquet          every episode's frames, in episode order
    videos/observation.images.sim/chunk-000/file-NNN.mp4   one file per episode (file index = episode)

pandas-style index metadata is written into ``tasks.parquet`` by hand (pandas is not installed here) so
that LeRobot's ``pd.read_parquet`` gets the task strings as its index, as it expects.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from studio.errors import StudioError

CODEBASE_VERSION = "v3.0"
VIDEO_KEY = "observation.images.sim"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"


@dataclass
class Episode:
    """One demo's episode: per-frame state (T, S) float32, action (T, S) float32, the task text, video frames."""

    demo_id: str
    task: str
    state: np.ndarray
    action: np.ndarray
    video: Path | None = None


def _follow_frames(plan: dict, times: np.ndarray) -> np.ndarray:
    """The demonstration frame the robot follows at each time (float; held before/after each follow)."""
    ts, fs = [], []
    for sk in plan.get("skills", []):
        if sk.get("event") == "follow" and sk.get("frames") and isinstance(sk.get("time"), list):
            ts += [float(sk["time"][0]), float(sk["time"][1])]
            fs += [float(sk["frames"][0]), float(sk["frames"][1])]
    if not ts:
        return np.zeros(len(times))
    return np.interp(times, ts, fs)


def episode_arrays(plan: dict, fps: float, tongs_width: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(state, action) of a plan JSON resampled at ``fps`` (see the module docstring)."""
    t = np.asarray(plan["times"], float)
    q = np.asarray(plan["positions"], float)
    g = np.asarray(plan["gripper"], float)
    if len(t) < 2:
        raise StudioError("the plan holds no motion; nothing to export as an episode")
    tk = np.arange(int(np.floor(t[-1] * fps + 1e-9)) + 1) / fps
    cols = [np.interp(tk, t, q[:, j]) for j in range(q.shape[1])] + [np.interp(tk, t, g)]
    if tongs_width is not None:
        w = np.asarray(tongs_width, float)
        ok = np.flatnonzero(np.isfinite(w))
        w = np.interp(np.arange(len(w)), ok, w[ok]) if ok.size else np.zeros(len(w))
        cols.append(np.interp(_follow_frames(plan, tk), np.arange(len(w)), w))
    state = np.stack(cols, axis=1).astype(np.float32)
    action = np.vstack([state[1:], state[-1:]])
    return state, action


def encode_video(src: Path, dest: Path, n_frames: int, fps: float, width: int = 320, height: int = 240) -> None:
    """Re-encode the first ``n_frames`` of ``src`` (the simulator's mp4, ``fps`` frames per plan second) as
    H.264 yuv420p at ``width`` x ``height``; a missing frame at the end repeats the last one."""
    import av

    dest.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(src)) as inp, av.open(str(dest), "w") as out:
        stream = out.add_stream("libx264", rate=int(round(fps)))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": "28", "preset": "veryfast", "g": "2"}
        last, k = None, 0
        for frame in inp.decode(video=0):
            if k >= n_frames:
                break
            last = frame.to_ndarray(width=width, height=height, format="rgb24")
            k = _put(out, stream, last, k)
        while last is not None and k < n_frames:
            k = _put(out, stream, last, k)
        out.mux(stream.encode())


def _put(out, stream, rgb: np.ndarray, k: int) -> int:
    """Encode ``rgb`` as frame ``k`` (pts in the stream's 1/fps time base); returns k + 1."""
    import av

    f = av.VideoFrame.from_ndarray(rgb, format="rgb24")
    f.pts = k
    out.mux(stream.encode(f))
    return k + 1


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


def _video_stats(paths: list[Path], step: int = 5) -> dict:
    """Per-channel stats of the videos (values in [0, 1], shape (3, 1, 1)) on every ``step``-th frame."""
    import av

    px = []
    for p in paths:
        with av.open(str(p)) as c:
            for i, fr in enumerate(c.decode(video=0)):
                if i % step == 0:
                    px.append(fr.to_ndarray(format="rgb24")[::8, ::8].reshape(-1, 3) / 255.0)
    a = np.vstack(px)
    s = _stats(a)
    return {k: (np.asarray(v).reshape(3, 1, 1).tolist() if k != "count" else [len(px)]) for k, v in s.items()}


def _tasks_table(tasks: list[str]):
    import pyarrow as pa

    meta = {"index_columns": ["task"], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    t = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return t.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def _features(names: list[str], video: tuple[int, int] | None, fps: float) -> dict:
    f = {"observation.state": {"dtype": "float32", "shape": [len(names)], "names": names},
         "action": {"dtype": "float32", "shape": [len(names)], "names": names}}
    if video:
        f[VIDEO_KEY] = {"dtype": "video", "shape": [video[1], video[0], 3], "names": ["height", "width", "channels"],
                        "info": {"video.height": video[1], "video.width": video[0], "video.codec": "h264",
                                 "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                                 "video.channels": 3, "has_audio": False}}
    for k in ("timestamp",):
        f[k] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        f[k] = {"dtype": "int64", "shape": [1], "names": None}
    return f


def write_lerobot(out: str | Path, episodes: list[Episode], state_names: list[str], fps: float, robot: str,
                  video_size: tuple[int, int] | None = (320, 240), on_episode: Callable[[], None] | None = None) -> dict:
    """Write ``episodes`` as a LeRobot v3 dataset in ``out`` (replaced); return info.json."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not episodes:
        raise StudioError("no demo has a plan to export; run 'studio batch' and fix the demos flagged there")
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    (out / "meta").mkdir(parents=True)
    tasks = sorted({e.task for e in episodes})
    cols: dict[str, list] = {k: [] for k in ("observation.state", "action", "timestamp", "frame_index",
                                             "episode_index", "index", "task_index")}
    ep_rows: dict[str, list] = {}
    index = 0
    videos = []
    for ei, e in enumerate(episodes):
        n = len(e.state)
        cols["observation.state"] += list(e.state)
        cols["action"] += list(e.action)
        cols["timestamp"] += list((np.arange(n) / fps).astype(np.float32))
        cols["frame_index"] += list(range(n))
        cols["episode_index"] += [ei] * n
        cols["index"] += list(range(index, index + n))
        cols["task_index"] += [tasks.index(e.task)] * n
        row = {"episode_index": ei, "tasks": [e.task], "length": n, "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": index, "dataset_to_index": index + n,
               "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
        if video_size:
            dest = out / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=0, file_index=ei)
            encode_video(e.video, dest, n, fps, *video_size)
            videos.append(dest)
            row.update({f"videos/{VIDEO_KEY}/chunk_index": 0, f"videos/{VIDEO_KEY}/file_index": ei,
                        f"videos/{VIDEO_KEY}/from_timestamp": 0.0, f"videos/{VIDEO_KEY}/to_timestamp": n / fps})
        for k, v in _episode_stats(e, fps).items():
            row[k] = v
        for k, v in row.items():
            ep_rows.setdefault(k, []).append(v)
        index += n
        if on_episode:
            on_episode()
    dim = len(state_names)
    table = pa.table({
        "observation.state": pa.array([np.asarray(s, np.float32) for s in cols["observation.state"]],
                                      pa.list_(pa.float32(), dim)),
        "action": pa.array([np.asarray(a, np.float32) for a in cols["action"]], pa.list_(pa.float32(), dim)),
        "timestamp": pa.array(cols["timestamp"], pa.float32()),
        **{k: pa.array(cols[k], pa.int64()) for k in ("frame_index", "episode_index", "index", "task_index")}})
    (out / "data/chunk-000").mkdir(parents=True)
    pq.write_table(table, out / DATA_PATH.format(chunk_index=0, file_index=0))
    (out / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(ep_rows), out / EPISODES_PATH)
    pq.write_table(_tasks_table(tasks), out / "meta/tasks.parquet")
    states = np.vstack([e.state for e in episodes])
    actions = np.vstack([e.action for e in episodes])
    stats = {"observation.state": _stats(states), "action": _stats(actions),
             "timestamp": _stats(np.asarray(cols["timestamp"])[:, None]),
             **{k: _stats(np.asarray(cols[k])[:, None]) for k in ("frame_index", "episode_index", "index", "task_index")}}
    if video_size:
        stats[VIDEO_KEY] = _video_stats(videos)
    (out / "meta/stats.json").write_text(json.dumps(stats, indent=1))
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot, "total_episodes": len(episodes),
            "total_frames": index, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 500, "fps": int(round(fps)), "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH if video_size else None,
            "features": _features(state_names, video_size, fps)}
    (out / "meta/info.json").write_text(json.dumps(info, indent=1))
    return info


def _episode_stats(e: Episode, fps: float) -> dict:
    """The per-episode stats columns (``stats/<feature>/<stat>``) LeRobot keeps in the episodes table."""
    n = len(e.state)
    out = {}
    for name, x in (("observation.state", e.state), ("action", e.action),
                    ("timestamp", (np.arange(n) / fps)[:, None]), ("frame_index", np.arange(n)[:, None])):
        for k, v in _stats(x).items():
            out[f"stats/{name}/{k}"] = v
    return out


def _sim_video(demo, settings: dict, folder: Path, plan: dict) -> Path:
    """The MuJoCo execution of ``plan`` as ``folder/sim.mp4`` (reused when newer than plan.json)."""
    from studio.dataset.batch import extract_demo, opened_demo
    from studio.exports import simulate_json

    path = folder / "sim.mp4"
    if path.exists() and path.stat().st_mtime >= (folder / "plan.json").stat().st_mtime:
        return path
    tmp = folder / ".sim.tmp.mp4"
    with opened_demo(demo, settings, folder) as (bundle, ann, st):
        ext = extract_demo(bundle, ann, st, folder)
        simulate_json(bundle, ext, plan, task=demo.task or bundle.meta.task, video=tmp)
    tmp.replace(path)
    return path


def export_lerobot(dataset: str | Path, out: str | Path, work: str | Path, task: str | None = None, fps: float = 30.0,
                   video: bool = True, settings: dict | None = None, on_episode: Callable[[], None] | None = None
                   ) -> tuple[dict, list[str]]:
    """The planned demos of ``dataset`` (results in ``work``, the layout of ``studio batch --out``, which
    must have run) as a LeRobot v3 dataset in ``out``; returns (info.json, one line per demo left out)."""
    from studio.dataset.folder import scan_dataset

    ds = scan_dataset(dataset)
    demos = ds.demos if task is None else ds.select(task)
    summary_path = Path(work) / "summary.json"
    if not summary_path.exists():
        raise StudioError(f"{summary_path}: missing; run 'studio batch {dataset} --out {work}' first")
    rows = {r["id"]: r for r in json.loads(summary_path.read_text())["demos"]}
    episodes, skipped, names, robot = [], [], None, None
    tongs = all((d.task or rows.get(d.id, {}).get("task")) == "tongs" for d in demos)
    for d in demos:
        folder = Path(work) / "demos" / d.id
        r = rows.get(d.id)
        if r is None or not (folder / "plan.json").exists() or r.get("plan_valid") is None:
            why = "not in the batch" if r is None else (r.get("error") or "no contact window")
            skipped.append(f"{d.id}: no plan ({why})")
            continue
        plan = json.loads((folder / "plan.json").read_text())
        if names is None:
            names, robot = list(plan["joint_names"]), plan["robot"]
        elif list(plan["joint_names"]) != names:
            skipped.append(f"{d.id}: planned for another robot ({plan['robot']}); batch every demo with one --robot")
            continue
        width = None
        if tongs:
            ext = json.loads((folder / "extraction.json").read_text())
            width = np.array([np.nan if w is None else w for w in (ext.get("tongs") or {}).get("opening_width") or []],
                             float)
        try:
            state, action = episode_arrays(plan, fps, width if tongs else None)
        except StudioError as e:
            skipped.append(f"{d.id}: {e}")
            continue
        meta = json.loads((d.bundle_path / "meta.json").read_text()) if (d.bundle_path / "meta.json").exists() else {}
        text = r["task"] or "demonstration"
        if meta.get("object_prompt"):
            text = f"{text}: {meta['object_prompt']}"
        vid = _sim_video(d, settings or {}, folder, plan) if video else None
        episodes.append(Episode(d.id, text, state, action, vid))
        if on_episode:
            on_episode()
    state_names = (names or []) + ["gripper"] + (["tongs_opening_width_m"] if tongs else [])
    info = write_lerobot(out, episodes, state_names, fps, robot or "unknown", (320, 240) if video else None)
    return info, skipped
