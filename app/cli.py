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
                                  frame_cache=True)
    for line in report.messages:
        print(line)
    print(f"wrote {report.path} ({report.frames} frames)")
    return 0


def _write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj))
    tmp.replace(path)


def _perception_settings(args):
    from studio.settings import load_settings

    st = load_settings(getattr(args, "settings", None)).perception
    if getattr(args, "tag_size", None) is not None:
        st = st.model_copy(update={"tag_size": args.tag_size})
    return st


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
    from studio.plan import PlanSettings
    from studio.settings import load_settings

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
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.plan import plan_extraction

    bundle = open_bundle(args.bundle)
    ext = extract(bundle, _perception_settings(args))
    plan = plan_extraction(bundle, ext, _plan_settings(args))
    return bundle, ext, plan


def cmd_plan(args) -> int:
    from studio.export import plan_json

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
    from studio.simulate import demo_object, simulate_plan

    bundle, ext, plan = _extract_and_plan(args)
    task = args.task or bundle.meta.task
    if task not in ("pick_place", "box_open", "tongs"):
        from studio.errors import StudioError

        raise StudioError("the bundle's meta.json names no task: pass --task pick_place|box_open|tongs")
    T0, size, place, extra = demo_object(bundle, ext, use_truth=args.truth)
    verdict = simulate_plan(plan, task, ext.table_height, T0, size, place, extra, video=args.video)
    verdict["plan_valid"] = plan.valid
    verdict["plan_problems"] = plan.validity["problems"][:10]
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
    from studio.errors import StudioError
    from studio.export import check_format, write_export
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.plan import plan_extraction

    fmt = check_format(args.format)
    bundle = open_bundle(args.bundle)
    st = _perception_settings(args)
    ext = None
    if not (args.plan and fmt.name in ("json", "csv", "ros")):   # those need only the plan
        with progress_bar("extracting", total=None) as advance:
            ext = extract(bundle, st, on_progress=lambda stage, k: advance())
    plan = None
    if fmt.name != "npz":
        if args.plan:
            plan = _read_json(args.plan, "the plan", "write it with 'studio plan --out'")
        else:
            from studio.export import plan_json

            with progress_bar("planning", total=None):
                plan = plan_json(plan_extraction(bundle, ext, _plan_settings(args)), ext)
    total = None
    if fmt.name == "html" and plan is not None and plan.get("times"):
        total = int(float(plan["times"][-1]) * 20.0) + 1
    label = {"mp4": "simulating and recording", "html": "recording the 3D replay"}.get(fmt.name, f"writing {fmt.name}")
    with progress_bar(label, total=total) as advance:
        info = write_export(fmt.name, args.out, plan, bundle=bundle, extraction=ext, task=args.task,
                            include_gripper=args.gripper, smoothing_window=st.tongs.smoothing_window,
                            on_step=advance)
    print(f"wrote {info['path']} ({info['bytes']} bytes, {fmt.description})")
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
        from app.bench_ui import main as bench_ui_main

        return bench_ui_main(["--runs", str(args.repeats)])
    from studio.bench import run_bench

    run_bench(args.what, args)
    return 0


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

    s = sub.add_parser("import", help="convert a ROS 1/2 bag or MCAP file into a bundle",
                       description="Convert sensor_msgs Image/CompressedImage/CameraInfo topics into a bundle.")
    s.add_argument("recording", help=".bag file, ROS 2 bag folder or .mcap file")
    s.add_argument("--out", required=True, help="bundle folder to write")
    s.add_argument("--color-topic", default=None)
    s.add_argument("--depth-topic", default=None)
    s.add_argument("--info-topic", default=None)
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("extract", help="find hands, objects, tags, contact windows and the 3D trajectory",
                       description="Run perception on a bundle and write the result as JSON.")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--out", default=None, help="result JSON to write (default: print a summary)")
    s.add_argument("--settings", default=None, help="settings JSON (see studio.settings; defaults otherwise)")
    s.add_argument("--tag-size", type=float, default=None, help="AprilTag side in metres (else meta.json's tag_size)")
    s.set_defaults(func=cmd_extract)

    s = sub.add_parser("evaluate", help="compare an extraction with the bundle's ground truth",
                       description="Print contact-window, trajectory, box and tag errors against ground_truth.json.")
    s.add_argument("bundle", help="synthetic bundle folder (with ground_truth.json)")
    s.add_argument("--result", default=None, help="an extraction JSON (default: extract now)")
    s.add_argument("--settings", default=None, help="settings JSON used when extracting now")
    s.add_argument("--tag-size", type=float, default=None)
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
        s.add_argument("--plan-settings", default=None, help="plan settings JSON (studio.plan.PlanSettings)")
        s.add_argument("--tag-size", type=float, default=None)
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
    s.add_argument("--tag-size", type=float, default=None)
    s.add_argument("--json", action="store_true", help="print JSON")
    s.set_defaults(func=cmd_grasps)

    s = sub.add_parser("export", help="export the plan (JSON, CSV, ROS YAML), tongs arrays, video or 3D replay",
                       description="Extract and plan the demonstration, then write one export: json (the plan as "
                                   "'studio plan' writes it), csv (time, joint positions, gripper), ros "
                                   "(trajectory_msgs/JointTrajectory YAML), npz (tongs state-action arrays), mp4 "
                                   "(MuJoCo simulation) or html (standalone 3D replay, opens without a server).")
    s.add_argument("bundle", help="bundle folder")
    s.add_argument("--format", required=True, help="json, csv, ros, npz, mp4 or html")
    s.add_argument("--out", required=True, help="file to write")
    s.add_argument("--plan", default=None, help="use this plan JSON ('studio plan --out') instead of planning")
    s.add_argument("--robot", default=None, help="panda (default), ur5 or a URDF path")
    s.add_argument("--ee-frame", default=None, help="end-effector frame of a URDF robot")
    s.add_argument("--speed", type=float, default=None, help="speed scaling in (0, 1]")
    s.add_argument("--settings", default=None, help="perception settings JSON")
    s.add_argument("--plan-settings", default=None, help="plan settings JSON (studio.plan.PlanSettings)")
    s.add_argument("--tag-size", type=float, default=None)
    s.add_argument("--task", default=None, help="mp4: pick_place, box_open or tongs (default: meta.json's task)")
    s.add_argument("--gripper", action="store_true", help="ros: add the finger joints (m) to the trajectory")
    s.set_defaults(func=cmd_export)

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
    s.add_argument("what", choices=["synth", "perception", "tags", "robot", "planning", "sim", "grasps", "ui"],
                   help="what to measure")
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
    s.add_argument("--demos", type=int, default=60, help="perception --wide: number of test demonstrations")
    s.add_argument("--robust", type=int, default=20, help="robot: seeds run with a random grasp-point offset <= 3 cm")
    s.add_argument("--truth", action="store_true", help="robot: simulate the object from the ground truth")
    s.add_argument("--truth-perception", action="store_true", help="robot: plan from the ground truth's contact "
                   "windows and trajectory instead of perception's (judges the robot side on its own)")
    s.add_argument("--moves", default=None, help="robot: also run the seeds with the demonstration moved on the "
                   "table ('all' or comma-separated names of studio.bench.robot.MOVES)")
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
