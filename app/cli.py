"""The ``studio`` command. A thin layer: parse arguments, call the library, print results.

Errors a user can cause (:class:`studio.errors.StudioError`) print one line and exit 2; nothing here
computes anything itself.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2))


def cmd_info(args) -> int:
    from studio.io import open_bundle

    bundle = open_bundle(args.bundle, deep=not args.quick)
    s = bundle.summary()
    if args.json:
        _print_json(s)
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"bundle {s['path']}", show_header=False)
    for k, v in s.items():
        if k != "path":
            t.add_row(k, str(v))
    Console().print(t)
    return 0


def cmd_synth(args) -> int:
    from studio.synth import TASKS, generate

    if args.task not in TASKS:
        raise SystemExit(f"studio synth: unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    from app.progress import progress_bar

    from studio.synth.conditions import parse_names

    with progress_bar(f"rendering {args.task}", total=args.frames) as advance:
        path = generate(args.task, args.out, seed=args.seed, frames=args.frames, width=args.width,
                        height=args.height, on_frame=advance, frame_cache=True, wide=args.wide,
                        conditions=parse_names(args.condition))
    print(f"wrote {path}")
    if args.wide or args.condition:
        import json

        gt = json.loads((path / "ground_truth.json").read_text())
        print(f"conditions: {', '.join(gt['conditions']['names'])}; interaction {gt['interaction']}, "
              f"contact windows {gt['contact_windows']}")
    return 0


def cmd_import(args) -> int:
    from studio.io.recordings import import_recording
    from app.progress import progress_bar

    with progress_bar("importing", total=None) as advance:
        report = import_recording(args.recording, args.out, color_topic=args.color_topic,
                                  depth_topic=args.depth_topic, info_topic=args.info_topic, on_frame=advance,
                                  frame_cache=True, max_pair_dt=args.max_pair_dt,
                                  depth_info_topic=args.depth_info_topic)
    for line in report.messages:
        print(line)
    print(f"wrote {report.path} ({report.frames} frames)")
    return 0


def _write_json_atomic(path: Path, obj) -> None:
    from studio.io.atomic import write_json_atomic

    write_json_atomic(path, obj, indent=None)


def _perception_settings(args):
    from studio.settings import load_settings

    from studio.perception.tag_sizes import parse_tag_size_args

    st = load_settings(getattr(args, "settings", None)).perception
    every, per_id = parse_tag_size_args(getattr(args, "tag_size", None))
    if every is not None:
        st = st.model_copy(update={"tag_size": every})
    if per_id:
        st = st.model_copy(update={"tongs": st.tongs.model_copy(update={"tag_sizes": {**st.tongs.tag_sizes, **per_id}}),
                                   "tags": True if st.tags is None else st.tags})   # sizes given: tags wanted
    return st


_TAG_SIZE_ARG = dict(action="append", default=None, metavar="[ID=]M",
                     help="AprilTag black square in metres: for every id (--tag-size 0.053) or one id (--tag-size "
                          "10=0.034; repeat it); beats meta.json's tag_sizes / tag_size")


_WORKER_MIN_FRAMES = 300    # from here on the worker process (~1 s to start) pays for itself in one extraction


def cmd_extract(args) -> int:
    from studio.io import open_bundle
    from studio.pipeline import extract, start_workers

    bundle = open_bundle(args.bundle)
    st = _perception_settings(args)
    if bundle.frame_cache_open and len(bundle) >= _WORKER_MIN_FRAMES:
        start_workers(wait=True)        # the second core (it reads the decoded-frame cache)
    from app.progress import progress_bar

    with progress_bar("extracting", total=None) as advance:
        result = extract(bundle, st, on_progress=lambda stage, k: advance())
    out = result.to_json()
    if args.out:
        _write_json_atomic(Path(args.out), out)
        print(f"wrote {args.out}")
    else:
        _print_json({k: out[k] for k in ("contact_windows", "warnings", "timing", "table_height")})
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{len(bundle)} frames in {result.timing['total_s']:.2f} s ({result.timing['fps']} frames/s"
          f"{', with the worker process' if result.timing.get('worker') else ''}); "
          f"contact windows {result.contact_windows}", file=sys.stderr)
    return 0


def _read_json(path: str, what: str, fix: str):
    """The JSON file at ``path``, or a StudioError naming it, what it should be and ``fix``."""
    from studio.errors import StudioError

    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise StudioError(f"{path}: cannot read {what} ({e}); {fix}") from None


def cmd_evaluate(args) -> int:
    from studio.errors import StudioError
    from studio.evaluate import evaluate
    from studio.io import open_bundle
    from studio.pipeline import extract

    bundle = open_bundle(args.bundle)
    gt = bundle.ground_truth()
    if gt is None:
        raise StudioError(f"{args.bundle}: no ground_truth.json; evaluate needs a synthetic bundle ('studio synth')")
    if args.result:
        result = _read_json(args.result, "the extraction result", "write it with 'studio extract --out'")
    else:
        result = extract(bundle, _perception_settings(args)).to_json()
    metrics = evaluate(result, gt)
    if args.json:
        _print_json(metrics)
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{args.bundle} against its ground truth", show_header=False)
    for k, v in metrics.items():
        if isinstance(v, float):
            v = f"{v * 1000:.1f} mm" if k.endswith("_m") else f"{v:.3f}"
        t.add_row(k, str(v))
    Console().print(t)
    return 0


def _plan_settings(args):
    from studio.planning.plan import PlanSettings

    data = {}
    if getattr(args, "plan_settings", None):
        try:
            data = json.loads(Path(args.plan_settings).read_text())
        except (OSError, ValueError) as e:
            from studio.errors import SettingsError

            raise SettingsError(f"{args.plan_settings}: cannot read plan settings ({e})") from None
    if args.robot:
        data["robot"] = args.robot
    if getattr(args, "ee_frame", None):
        data["ee_frame"] = args.ee_frame
    if getattr(args, "speed", None) is not None:
        data["speed"] = args.speed
    try:
        return PlanSettings.model_validate(data)
    except Exception as e:  # pydantic ValidationError
        from studio.errors import SettingsError

        raise SettingsError(f"invalid plan settings: {e}") from None


def _extract_and_plan(args):
    """Extract the bundle and plan it through the session service's one planning call (REST's and the page's:
    :func:`studio.service.planning.plan_for`), with the settings of the command line and no user grasps."""
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.service.planning import PlanRequest, plan_for

    bundle = open_bundle(args.bundle)
    ext = extract(bundle, _perception_settings(args))
    plan = plan_for(bundle, ext, PlanRequest(_plan_settings(args), None))
    return bundle, ext, plan


def cmd_plan(args) -> int:
    from studio.exports import plan_json

    bundle, ext, plan = _extract_and_plan(args)
    out = plan_json(plan, ext)
    if args.out:
        _write_json_atomic(Path(args.out), out)
        print(f"wrote {args.out}")
    v = plan.validity
    print(f"{plan.robot}: {len(plan.times)} samples over {plan.times[-1]:.2f} s, planned in "
          f"{plan.timing['total_ms']:.0f} ms; valid: {v['valid']} ({len(v['problems'])} problem(s))", file=sys.stderr)
    for p in v["problems"][:10]:
        print(f"  - {p['kind']} at frame {p['frame']}: {p['cause']}; fix: {p['fix']}", file=sys.stderr)
    return 0


def cmd_simulate(args) -> int:
    from studio.service.simulation import require_task, simulate_for

    bundle, ext, plan = _extract_and_plan(args)
    task = require_task(args.task or bundle.meta.task)   # the CLI assumes no task
    verdict = simulate_for(bundle, ext, plan, task=task, use_truth=args.truth, video=args.video)
    if args.json:
        _print_json(verdict)
    else:
        print(f"success: {verdict['success']}")
        for r in verdict["reasons"]:
            print(f"  - {r}")
        for k in ("lift_height", "place_error", "lid_angle_deg", "box_pushed"):
            if verdict.get(k) is not None:
                print(f"  {k}: {verdict[k]}")
    return 0


def cmd_grasps(args) -> int:
    from studio.grasps import GripperGeometry, propose_grasps
    from studio.io import open_bundle
    from studio.pipeline import extract

    bundle = open_bundle(args.bundle)
    ext = extract(bundle, _perception_settings(args))
    gripper = GripperGeometry.ur() if args.robot == "ur5" else GripperGeometry.panda()
    out = []
    for s, e in ext.contact_windows or [[0, 0]]:
        seg = ext.trajectory_world[s:e + 1]
        ok = np.all(np.isfinite(seg), axis=1)
        contact = seg[int(np.argmax(ok))] if ok.any() else None
        res = propose_grasps(bundle, ext.object_boxes, ext.hand_boxes, s, contact, gripper, top=args.top)
        out.append({"window": [s, e], "contact_point": None if contact is None else np.round(contact, 4).tolist(),
                    **res.to_json()})
    if args.json:
        _print_json(out)
        return 0
    for w in out:
        print(f"window {w['window']}: {len(w['candidates'])} grasp(s)")
        for i, c in enumerate(w["candidates"]):
            p = np.array(c["T_world_grasp"])[:3, 3]
            parts = ", ".join(f"{k} {v:.2f}" for k, v in c["parts"].items())
            print(f"  {i + 1}. at {np.round(p, 3).tolist()} m, width {c['width'] * 1000:.0f} mm, score {c['score']:.3f} ({parts})")
        for wn in w.get("warnings", []):
            print(f"  warning: {wn}")
    return 0


def cmd_export(args) -> int:
    from app.progress import progress_bar
    from studio.exports import check_format, write_export
    from studio.exports.write import PLAN_ONLY
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.planning.plan import plan_extraction

    fmt = check_format(args.format)
    bundle = open_bundle(args.bundle)
    st = _perception_settings(args)
    ext = None
    if not (args.plan and fmt.name in PLAN_ONLY):   # those need only the plan
        with progress_bar("extracting", total=None) as advance:
            ext = extract(bundle, st, on_progress=lambda stage, k: advance())
    plan = None
    if fmt.name != "npz":
        if args.plan:
            plan = _read_json(args.plan, "the plan", "write it with 'studio plan --out'")
        else:
            from studio.exports import plan_json

            with progress_bar("planning", total=None):
                plan = plan_json(plan_extraction(bundle, ext, _plan_settings(args)), ext)
    total = None
    if fmt.name == "html" and plan is not None and plan.get("times"):
        total = int(float(plan["times"][-1]) * 20.0) + 1
    if fmt.name in ("mcap", "rosbag2", "rrd"):
        total = len(bundle)
    label = {"mp4": "simulating and recording", "html": "recording the 3D replay"}.get(
        fmt.name, "simulating and writing frames" if fmt.name in ("mcap", "rosbag2", "rrd") else f"writing {fmt.name}")
    with progress_bar(label, total=total) as advance:
        info = write_export(fmt.name, args.out, plan, bundle=bundle, extraction=ext, task=args.task,
                            include_gripper=args.gripper, smoothing_window=st.tongs.smoothing_window,
                            on_step=advance, ros=args.ros)
    print(f"wrote {info['path']} ({info['bytes']} bytes, {fmt.description})")
    if info.get("note"):
        print(info["note"], file=sys.stderr)
    if "verdict" in info:
        v = info["verdict"]
        print(f"simulation: {'success' if v.get('success') else 'failure'}"
              + "".join(f"; {r}" for r in v.get("reasons", [])[:3]), file=sys.stderr)
    return 0


def cmd_serve(args) -> int:
    from app.serve import serve

    serve(sessions_dir=Path(args.sessions), host=args.host, port=args.port, viser_port=args.viser_port,
          sample=not args.no_sample)
    return 0


def cmd_bench(args) -> int:
    if args.what == "ui":   # the browser benchmark lives with the app (headless Chromium)
        from benchmarks.ui import main as bench_ui_main

        return bench_ui_main(["--runs", str(args.repeats)])
    from benchmarks import run_bench

    run_bench(args.what, args)
    return 0


def _batch_settings(args) -> dict:
    """``{"settings": ..., "plan": ...}`` for every demo of a batch from --settings / --plan-settings / --robot."""
    from studio.settings import load_settings

    out: dict = {}
    if getattr(args, "settings", None):
        load_settings(args.settings)    # validates, naming the file
        out["settings"] = _read_json(args.settings, "the settings", "see studio/settings.py")
    plan = {}
    if getattr(args, "plan_settings", None):
        plan = _read_json(args.plan_settings, "the plan settings", "see studio.planning.plan.PlanSettings")
    if getattr(args, "robot", None):
        plan["robot"] = args.robot
    if plan:
        _plan_settings(argparse.Namespace(plan_settings=args.plan_settings, robot=args.robot))  # validates
        out["plan"] = plan
    return out


def cmd_batch(args) -> int:
    from rich.console import Console

    from app.progress import progress_bar
    from studio.dataset.runner import run_batch

    from studio.dataset.folder import DatasetError, scan_dataset

    try:
        total = len(scan_dataset(args.dataset).demos)
    except DatasetError:
        total = None    # run_batch writes the summary with the problem, then raises it
    with progress_bar("demos", total=total) as advance:
        res = run_batch(args.dataset, args.out, workers=args.workers, address=args.address,
                        settings=_batch_settings(args), on_row=lambda r: advance(), max_calls=args.max_calls)
    s, run = res.summary, res.run
    c = s["counts"]
    con = Console(stderr=True)
    for d in s["demos"]:
        if d["error"]:
            con.print(f"[red]{d['id']}[/red]: {d['error']}", highlight=False, soft_wrap=True)
        elif d["flags"]:
            con.print(f"[yellow]{d['id']}[/yellow]: {', '.join(d['flags'])}"
                      + (f" ({d['warnings'][-1]})" if d["warnings"] else ""), highlight=False, soft_wrap=True)
    for w in s["warnings"]:
        con.print(f"warning: {w}", highlight=False, soft_wrap=True)
    print(f"{c['demos']} demo(s): {c['ok']} processed, {c['errors']} error(s), {c['success']} simulated "
          f"successfully, {c['no_contact']} without contact; {run['jobs']} run now in {run['jobs_s']:.1f} s "
          f"({run['workers']} worker(s){', cluster ' + run['address'] if run['address'] else ''}); wrote "
          f"{Path(args.out) / 'summary.json'}, summary.csv, report.html")
    return 0


def cmd_generalize(args) -> int:
    from app.progress import progress_bar
    from studio.dataset.generalize import GeneralizeSettings, generalize
    from studio.dataset.model_plan import load_paths, plan_model
    from studio.errors import StudioError

    if not args.out and not args.view:
        raise StudioError("generalize needs --out MODEL.json (write the model) or --view (show it in the browser)")
    model_path = Path(args.out or Path(args.dataset).resolve().with_name(Path(args.dataset).resolve().name + "-model.json"))
    work = Path(args.work) if args.work else model_path.with_name(model_path.stem + "-work")
    settings = _batch_settings(args)
    with progress_bar("reading demos", total=None) as advance:
        paths, task, skipped = load_paths(args.dataset, work, args.task, tuple(args.exclude or ()), settings,
                                          on_demo=lambda _i: advance(), frame=args.frame)
    for line in skipped:
        print(f"left out {line}", file=sys.stderr)
    gst = GeneralizeSettings(align=args.align, max_components=args.max_components, aperture=args.aperture,
                             frame=args.frame)
    model = generalize(paths, gst, task=task)
    out = model.to_json()
    print(f"{task}: {len(paths)} demo(s) aligned by {args.align} onto {model.reference} in the {args.frame} frame; "
          f"BIC chose {model.n_components} Gaussian(s) (of {min(model.bic)}..{max(model.bic)})")
    for i in model.outliers:
        print(f"far from the others: {i} (RMS DTW distance to the mean {model.distances[i] * 100:.1f} cm, median "
              f"{float(np.median(list(model.distances.values()))) * 100:.1f} cm; exclude with --exclude {i})")
    if args.out:
        if not (args.no_plan or args.view):
            with progress_bar("planning and simulating the mean", total=None):
                out["robot"] = plan_model(model, args.dataset, work, settings)
            r = out["robot"]
            print(f"the GMR mean planned: valid {r['plan_valid']}, simulated success {r['success']}"
                  + "".join(f"; {w}" for w in r["warnings"][:4]))
        _write_json_atomic(Path(args.out), out)
        print(f"wrote {args.out}")
    if args.view:
        from app.generalize.serve import serve_generalize

        serve_generalize(paths, gst, task, host=args.host, port=args.viser_port,
                         notes=[f"left out {line}" for line in skipped])
    return 0


def cmd_export_dataset(args) -> int:
    from app.progress import progress_bar
    from studio.dataset.folder import DatasetError, scan_dataset
    from studio.dataset.lerobot import export_lerobot
    from studio.dataset.runner import run_batch
    from studio.errors import StudioError

    if args.format != "lerobot":
        raise StudioError(f"unknown dataset format {args.format!r}; choose lerobot")
    work = Path(args.work) if args.work else Path(args.out).with_name(Path(args.out).name + "-work")
    settings = _batch_settings(args)
    try:
        total = len(scan_dataset(args.dataset).demos)
    except DatasetError:
        total = None
    with progress_bar("batch (cached demos are skipped)", total=total) as advance:
        run_batch(args.dataset, work, workers=args.workers, settings=settings, on_row=lambda r: advance())
    with progress_bar("episodes", total=total) as advance:
        info, skipped = export_lerobot(args.dataset, args.out, work, task=args.task, fps=args.fps,
                                       video=not args.no_video, settings=settings, on_episode=advance)
    for line in skipped:
        print(f"left out {line}", file=sys.stderr)
    print(f"wrote {args.out}: LeRobot {info['codebase_version']}, {info['total_episodes']} episode(s), "
          f"{info['total_frames']} frames at {info['fps']} fps, {info['total_tasks']} task(s), robot {info['robot_type']}")
    return 0



def _add_demo_job_args(s: argparse.ArgumentParser) -> None:
    """The settings every dataset command passes to each demo's job (extract -> plan -> simulate)."""
    s.add_argument("--settings", default=None, help="perception settings JSON for every demo")
    s.add_argument("--plan-settings", default=None, help="plan settings JSON (studio.planning.plan.PlanSettings)")
    s.add_argument("--robot", default=None, help="panda (default), ur5 or a URDF path")

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="studio", description="Turn one human RGB-D demonstration into a robot plan.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("info", help="summarise and validate a demonstration bundle",
                       description="Print a bundle's frames, size, fps, depth coverage and camera pose, or its problems (exit 2).")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--quick", action="store_true", help="decode only the first and last frames")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("synth", help="render a synthetic demonstration with ground truth",
                       description="Render RGB-D frames of a human-like hand doing TASK with MuJoCo, plus ground_truth.json.")
    s.add_argument("task", help="pick_place, box_open or tongs")
    s.add_argument("--out", required=True, help="bundle folder to write")
    s.add_argument("--seed", type=int, default=0, help="varies poses, speed, hand, lighting, camera, noise")
    s.add_argument("--frames", type=int, default=150, help="number of frames (at 30 fps)")
    s.add_argument("--width", type=int, default=640)
    s.add_argument("--height", type=int, default=480)
    s.add_argument("--wide", action="store_true",
                   help="draw from the wide distribution (pick_place, box_open): object size 0.3-1.5 x the hand, "
                        "toy/cup/cube/bottle of any colour, camera elevation 15-85 deg, azimuth, distance 0.5-1.5 m, "
                        "field of view, approach side, grasp/push/pass, idle hand, distractors, sleeve, lighting, "
                        "depth noise and holes, box size/handle/position/height; tuning seeds 1000-1199, "
                        "test seeds 2000-2199 (docs/synth.md)")
    s.add_argument("--condition", default=None, metavar="NAMES",
                   help="force named conditions of the wide distribution (implies --wide), comma-separated, e.g. "
                        "small_object,steep_camera,approach_left,push; the list is in docs/synth.md")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("import", help="convert a ROS 1/2 bag, MCAP file or TUM RGB-D folder into a bundle",
                       description="Convert sensor_msgs Image/CompressedImage/CameraInfo topics (ROS 1 bag, ROS 2 "
                                   "bag, MCAP with ROS 2 or Foxglove schemas) or a TUM RGB-D folder into a bundle; "
                                   "depth in its own camera (RealSense) is registered to the colour camera.")
    s.add_argument("recording", help=".bag file, ROS 2 bag folder, .mcap file or TUM RGB-D folder (rgb.txt, depth.txt)")
    s.add_argument("--out", required=True, help="bundle folder to write")
    s.add_argument("--color-topic", default=None)
    s.add_argument("--depth-topic", default=None)
    s.add_argument("--info-topic", default=None)
    s.add_argument("--depth-info-topic", default=None, help="CameraInfo of the depth camera when depth is not "
                   "registered to colour (default: chosen by the depth topic's namespace)")
    s.add_argument("--max-pair-dt", type=float, default=None, metavar="S",
                   help="seconds a depth frame may be from its colour frame (default: half a colour frame period)")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("extract", help="find hands, objects, tags, contact windows and the 3D trajectory",
                       description="Run perception on a bundle and write the result as JSON.")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--out", default=None, help="result JSON to write (default: print a summary)")
    s.add_argument("--settings", default=None, help="settings JSON (see studio.settings; defaults otherwise)")
    s.add_argument("--tag-size", **_TAG_SIZE_ARG)
    s.set_defaults(func=cmd_extract)

    s = sub.add_parser("evaluate", help="compare an extraction with the bundle's ground truth",
                       description="Print contact-window, trajectory, box and tag errors against ground_truth.json.")
    s.add_argument("bundle", help="synthetic bundle folder (with ground_truth.json)")
    s.add_argument("--result", default=None, help="an extraction JSON (default: extract now)")
    s.add_argument("--settings", default=None, help="settings JSON used when extracting now")
    s.add_argument("--tag-size", **_TAG_SIZE_ARG)
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_evaluate)

    for name, func, helptext in (("plan", cmd_plan, "retarget and plan the robot (IK, OMPL, timing, validity)"),
                                 ("simulate", cmd_simulate, "plan, execute in MuJoCo and judge the result")):
        s = sub.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:] + ".")
        s.add_argument("bundle", help="bundle folder")
        s.add_argument("--robot", default=None, help="panda (default), ur5 or a URDF path")
        s.add_argument("--ee-frame", default=None, help="end-effector frame of a URDF robot")
        s.add_argument("--speed", type=float, default=None, help="speed scaling in (0, 1]")
        s.add_argument("--settings", default=None, help="perception settings JSON")
        s.add_argument("--plan-settings", default=None, help="plan settings JSON (studio.planning.plan.PlanSettings)")
        s.add_argument("--tag-size", **_TAG_SIZE_ARG)
        if name == "plan":
            s.add_argument("--out", default=None, help="plan JSON to write")
        else:
            s.add_argument("--video", default=None, help="write the simulation as mp4")
            s.add_argument("--json", action="store_true", help="print the verdict as JSON")
            s.add_argument("--task", default=None, help="pick_place, box_open or tongs (default: meta.json's task)")
            s.add_argument("--truth", action="store_true", help="simulate the object from the synthetic ground truth")
        s.set_defaults(func=func)

    s = sub.add_parser("grasps", help="ranked parallel-jaw grasps on the object near the demonstrated contact",
                       description="Crop the object's point cloud, remove planes, cluster, sample and rank grasps.")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--top", type=int, default=5, help="grasps to list per contact window")
    s.add_argument("--robot", default="panda", help="panda or ur5 (gripper geometry)")
    s.add_argument("--settings", default=None, help="perception settings JSON")
    s.add_argument("--tag-size", **_TAG_SIZE_ARG)
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_grasps)

    s = sub.add_parser("export", help="export the plan (JSON, CSV, ROS YAML), tongs arrays, video, 3D replay, "
                       "MCAP, ROS 2 bag or rerun recording",
                       description="Extract and plan the demonstration, then write one export: json (the plan as "
                                   "'studio plan' writes it), csv (time, joint positions, gripper), ros "
                                   "(trajectory_msgs/JointTrajectory YAML for 'ros2 topic pub'), npz (tongs "
                                   "state-action arrays), mp4 (MuJoCo simulation, H.264), html (standalone 3D "
                                   "replay, opens without a server), mcap / rosbag2 (plan, simulated joint states "
                                   "and TF, the demonstration's images, the grasp path; rosbag2 is a folder, or a "
                                   "zip when --out ends in .zip) or rrd (rerun recording).")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--format", required=True, help="json, csv, ros, npz, mp4, html, mcap, rosbag2 or rrd")
    s.add_argument("--out", required=True, help="file to write")
    s.add_argument("--plan", default=None, help="use this plan JSON ('studio plan --out') instead of planning")
    s.add_argument("--robot", default=None, help="panda (default), ur5 or a URDF path")
    s.add_argument("--ee-frame", default=None, help="end-effector frame of a URDF robot")
    s.add_argument("--speed", type=float, default=None, help="speed scaling in (0, 1]")
    s.add_argument("--settings", default=None, help="perception settings JSON")
    s.add_argument("--plan-settings", default=None, help="plan settings JSON (studio.planning.plan.PlanSettings)")
    s.add_argument("--tag-size", **_TAG_SIZE_ARG)
    s.add_argument("--task", default=None, help="mp4: pick_place, box_open or tongs (default: meta.json's task)")
    s.add_argument("--gripper", action="store_true", help="ros: add the gripper's own JointTrajectory (its actuated "
                   "joint, m) as a second YAML document")
    s.add_argument("--ros", type=int, choices=(1, 2), default=2, help="ros: ROS 2 (Humble, Jazzy; default) or ROS 1 "
                   "field names")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("batch", help="extract, plan and simulate every demonstration of a dataset (Ray)",
                       description="Run every demonstration of DATASET (a folder of bundles, sessions or recordings) "
                                   "through extraction, planning and simulation on Ray; write OUT/summary.json, "
                                   "summary.csv, report.html and per-demo results. Finished demos are skipped on "
                                   "a rerun (cached by their inputs).")
    s.add_argument("dataset", help="dataset folder (bundles, session folders, .bag/.mcap recordings)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--workers", type=int, default=1, help="demos at once on local Ray (its CPUs)")
    s.add_argument("--address", default=None, help="a running Ray cluster (ray start --head ...) instead of local Ray")
    s.add_argument("--max-calls", type=int, default=25, help="demos per Ray worker process before it is replaced")
    _add_demo_job_args(s)
    s.set_defaults(func=cmd_batch)

    s = sub.add_parser("generalize", help="one motion from several demonstrations of a task (DTW, GMM/BIC, GMR)",
                       description="Align the demos of one task in time, fit a GMM on (t, x, y, z) with k-means "
                                   "initialisation and BIC model selection, regress the mean path and covariance "
                                   "with GMR, and plan and simulate the mean like one demonstration.")
    s.add_argument("dataset", help="dataset folder (as for 'studio batch')")
    s.add_argument("--out", default=None, help="model JSON to write")
    s.add_argument("--task", default=None, help="the task to generalise (needed when the dataset mixes tasks)")
    s.add_argument("--align", default="dtw", choices=["dtw", "phases"], help="time alignment")
    s.add_argument("--frame", default="world", choices=["world", "object"],
                   help="fit the paths in the world, or relative to the object at the grasp and the target after it")
    s.add_argument("--view", action="store_true", help="show the demos, the GMR mean, its covariance tube and the "
                   "Gaussians in the browser (viser); untick demos to refit; Ctrl-C to stop")
    s.add_argument("--host", default="127.0.0.1", help="--view: address to serve on")
    s.add_argument("--viser-port", type=int, default=8090, help="--view: port of the 3D view")
    s.add_argument("--exclude", action="append", metavar="ID", help="leave out this demo (repeatable)")
    s.add_argument("--max-components", type=int, default=12, help="most Gaussians BIC may choose")
    s.add_argument("--aperture", action="store_true", help="also model the tongs' opening width")
    s.add_argument("--work", default=None, help="work folder (a 'studio batch --out' folder is reused; default "
                   "MODEL-work next to the model)")
    s.add_argument("--no-plan", action="store_true", help="fit only; do not plan and simulate the mean")
    _add_demo_job_args(s)
    s.set_defaults(func=cmd_generalize)

    s = sub.add_parser("export-dataset", help="every planned demonstration as one LeRobot v3 dataset",
                       description="Batch the dataset (finished demos are cached), then write one LeRobot v3 episode "
                                   "per planned demo: state = planned joints + gripper (+ tongs opening width), "
                                   "action = the next commanded target, the simulated execution as H.264 video.")
    s.add_argument("dataset", help="dataset folder (as for 'studio batch')")
    s.add_argument("--format", default="lerobot", help="lerobot")
    s.add_argument("--out", required=True, help="dataset folder to write (replaced)")
    s.add_argument("--work", default=None, help="batch output folder (default OUT-work)")
    s.add_argument("--task", default=None, help="export only this task")
    s.add_argument("--fps", type=float, default=30.0, help="frames per second of the episodes")
    s.add_argument("--no-video", action="store_true", help="state and action only")
    s.add_argument("--workers", type=int, default=1, help="local Ray workers for the batch")
    _add_demo_job_args(s)
    s.set_defaults(func=cmd_export_dataset)

    s = sub.add_parser("serve", help="serve the studio in the browser",
                       description="Start the FastAPI app (landing page, /api) and the viser studio.")
    s.add_argument("--sessions", default="sessions", help="session store folder")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8080)
    s.add_argument("--viser-port", type=int, default=8081)
    s.add_argument("--no-sample", action="store_true", help="do not create the sample demonstration session")
    s.set_defaults(func=cmd_serve)

    s = sub.add_parser("bench", help="benchmarks that print figures",
                       description="Run a benchmark and print its figures (medians over repeats).")
    s.add_argument("what", choices=["synth", "perception", "tags", "robot", "planning", "sim", "grasps", "ui",
                                    "handpose", "hands", "dataset"], help="what to measure")
    s.add_argument("--repeats", type=int, default=3, help="repeats per figure (synth), page openings (ui)")
    s.add_argument("--frames", type=int, default=60, help="frames per demonstration (synth: 60, perception: 150)")
    s.add_argument("--seeds", type=int, default=None,
                   help="seeds per task (default: 5 for perception and robot, 10 for grasps)")
    s.add_argument("--data", default="out/bench", help="folder for generated benchmark demonstrations (reused)")
    s.add_argument("--wide", action="store_true",
                   help="perception: figures per condition (small object, steep camera, push, pass, distractor, "
                        "...) on the wide synthetic distribution's TEST seeds 2000-2199 (2/3 pick_place, 1/3 "
                        "box_open; 90 frames at 480x360, rendered once into ~/.cache/studio/synth); the tuning "
                        "seeds 1000-1199 are for tuning only (docs/synth.md)")
    s.add_argument("--tuning", action="store_true", help="perception --wide: the TUNING seeds 1000.. instead of "
                   "the test seeds (for tuning rules; report figures on the test seeds)")
    s.add_argument("--oracle-hand", action="store_true", help="perception --wide: a diagnostic with the render's "
                   "true hand box and grasp point instead of the hand detector's (judges the object and contact "
                   "stages alone; not the product's figure)")
    s.add_argument("--demos", type=int, default=None, help="perception --wide: number of test demonstrations "
                   "(default 60); handpose: wide test demonstrations for the trajectory figure (default 20); "
                   "dataset: demos in the one batch (default 250)")
    s.add_argument("--robust", type=int, default=20, help="robot: seeds run with a random grasp-point offset <= 3 cm")
    s.add_argument("--truth", action="store_true", help="robot: simulate the object from the ground truth")
    s.add_argument("--truth-perception", action="store_true", help="robot: plan from the ground truth's contact "
                   "windows and trajectory instead of perception's (judges the robot side on its own)")
    s.add_argument("--keypoints", choices=["truth", "detector"], default="truth", help="handpose: the synthetic "
                   "hand's true keypoints with pixel noise, or the hand detector's")
    s.add_argument("--noise-px", type=float, default=3.0, help="handpose: pixel noise added to the true keypoints")
    s.add_argument("--throughput-demos", type=int, default=16, help="dataset: demos timed with 1 and 2 workers")
    s.add_argument("--moves", default=None, help="robot: also run the seeds with the demonstration moved on the "
                   "table ('all' or comma-separated names of benchmarks.robot.MOVES)")
    s.add_argument("--fixed-base", action="store_true", help="robot: plan from the fixed default base (no search)")
    s.add_argument("--tasks", default=None, help="robot: comma-separated tasks (default pick_place,box_open)")
    s.add_argument("--wide-demos", type=int, default=0, help="robot: also the grasps among the first N wide test "
                   "demonstrations already rendered (bench perception --wide renders them)")
    s.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    from studio.errors import BundleError, StudioError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except BundleError as e:
        print(f"studio {args.command}: {len(e.problems)} problem(s):", file=sys.stderr)
        for prob in e.problems:
            print(f"  - {prob}", file=sys.stderr)
        return 2
    except StudioError as e:
        print(f"studio {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"studio {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
