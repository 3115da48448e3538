"""Benchmark commands (``studio bench WHAT``): each prints figures, medians over repeats."""

from __future__ import annotations


def run_bench(what: str, args) -> None:
    """Dispatch ``studio bench WHAT``."""
    if getattr(args, "seeds", None) is None:
        args.seeds = 10 if what == "grasps" else 5
    if what == "synth":
        from benchmarks.synth import bench_synth

        bench_synth(repeats=args.repeats, frames=args.frames)
    elif what == "perception":
        from benchmarks.perception import bench_perception

        bench_perception(seeds=args.seeds, frames=args.frames if args.frames != 60 else 150, data=args.data,
                         wide=getattr(args, "wide", False), demos=getattr(args, "demos", None) or 60,
                         tuning=getattr(args, "tuning", False), oracle_hand=getattr(args, "oracle_hand", False))
    elif what == "robot":
        from benchmarks.robot import bench_robot

        from benchmarks.robot import MOVES, TASKS

        moves = getattr(args, "moves", None) or ""
        moves = tuple(MOVES) if moves == "all" else tuple(m.strip() for m in moves.split(",") if m.strip())
        bad = [m for m in moves if m not in MOVES]
        if bad:
            from studio.errors import StudioError

            raise StudioError(f"unknown --moves {', '.join(bad)}: use 'all' or some of {', '.join(MOVES)}")
        tasks = tuple(t.strip() for t in (getattr(args, "tasks", None) or ",".join(TASKS)).split(",") if t.strip())
        bench_robot(seeds=args.seeds, robust=args.robust, frames=args.frames if args.frames != 60 else 150,
                    data=args.data, use_truth=args.truth, truth_perception=getattr(args, "truth_perception", False),
                    moves=moves, base_search=not getattr(args, "fixed_base", False), tasks=tasks,
                    wide=int(getattr(args, "wide_demos", 0) or 0))
    elif what == "planning":
        from benchmarks.planning import bench_planning

        bench_planning()
    elif what == "sim":
        from benchmarks.sim import bench_sim

        bench_sim()
    elif what == "grasps":
        from benchmarks.grasps import bench_grasps

        bench_grasps(range(args.seeds), args.data)
    elif what in ("handpose", "hands"):
        _bench_hands(what, args)
    elif what == "dataset":
        from benchmarks.dataset import bench_dataset

        bench_dataset(n=getattr(args, "demos", None) or 250, k=getattr(args, "throughput_demos", 16), data=args.data,
                      seeds=args.seeds)
    elif what == "tags":
        from benchmarks.tags import bench_tags_real

        bench_tags_real()
    else:  # argparse restricts the choices
        raise ValueError(what)


def _bench_hands(what: str, args) -> None:
    """``studio bench handpose`` (3D keypoints, gripper) and ``studio bench hands`` (the 2D detectors)."""
    frames = args.frames if args.frames != 60 else 150
    if what == "handpose":
        from benchmarks.handpose import TEST_SEEDS, bench_handpose

        seeds = TEST_SEEDS if args.seeds == 5 else range(100, 100 + args.seeds)
        bench_handpose(seeds=seeds, frames=frames, data=args.data, source=args.keypoints, noise_px=args.noise_px)
        from benchmarks.handpose import bench_trajectory

        bench_trajectory(seeds=seeds, frames=frames, data=args.data,
                         wide_demos=20 if getattr(args, "demos", None) is None else args.demos)
    elif getattr(args, "wide", False):       # the hand detector alone on the wide demos (docs/hands.md)
        from benchmarks.hands import bench_hands_wide

        bench_hands_wide(demos=getattr(args, "demos", None) or 60, tuning=getattr(args, "tuning", False))
    else:
        from benchmarks.hands import bench_hands

        bench_hands(seeds=args.seeds, frames=frames, data=args.data, out=args.data, repeats=args.repeats)
