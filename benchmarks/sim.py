"""Simulation speed: real-time factor of :func:`studio.sim.execute.execute` (the Python control loop) on
scripted Panda plans, bare ``mj_step`` for comparison, and the video rendering cost.

Real-time factor = simulated seconds / seconds spent (rendering excluded), reported on the wall clock and
on the stepping thread's CPU clock (the CPU figure is what the machine can do when other processes
compete for the cores; the wall figure is what a user waits). Target: >= 50x.
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TARGET_RTF = 50.0


def _scenes():
    from studio.robot.models import load_robot
    from studio.sim.scene import build_sim_scene
    from studio.transforms import make_T, rot_z

    robot = load_robot("panda")
    h = 0.75
    pick = build_sim_scene(robot, "pick_place", h, make_T(rot_z(0.3), [0.05, 0.0, h]), [0.12, 0.06, 0.07])
    box = build_sim_scene(robot, "box_open", h, make_T(rot_z(0.1), [0.0, -0.05, h]), [0.22, 0.17, 0.1])
    return pick, box


def bench_sim(repeats: int = 3, video: bool = True, quiet: bool = False) -> dict:
    """Measure and print the real-time factors (median over ``repeats``); returns the figures."""
    import mujoco

    from studio.sim.execute import execute
    from benchmarks.scripted import lid_open_plan, pick_place_plan
    from studio.sim.verdict import judge

    pick, box = _scenes()
    (t1, q1, g1), demo = pick_place_plan(pick, [-0.12, -0.08])
    t2, q2, g2 = lid_open_plan(box)
    out: dict = {"timestep_s": float(pick.model.opt.timestep), "target_rtf": TARGET_RTF}
    for name, sc, plan, dm in (("pick_place", pick, (t1, q1, g1), demo), ("box_open", box, (t2, q2, g2), {})):
        wall, cpu, ok = [], [], []
        for _ in range(repeats):
            run = execute(sc, *plan)
            wall.append(run.real_time_factor)
            cpu.append(run.cpu_real_time_factor)
            ok.append(judge(run, name, dm).success)
        out[name] = {"sim_seconds": round(run.sim_seconds, 2), "steps": int(len(run.t)),
                     "rtf_wall": round(float(np.median(wall)), 1), "rtf_cpu": round(float(np.median(cpu)), 1),
                     "success": all(ok)}
    # bare stepping of the same scene (no Python work between steps)
    m, d = pick.model, pick.data
    pick.reset()
    pick.set_robot_state(q1[0])
    n = 2000
    t0, c0 = time.perf_counter(), time.thread_time()
    mujoco.mj_step(m, d, nstep=n)
    out["bare_step_rtf_wall"] = round(n * m.opt.timestep / (time.perf_counter() - t0), 1)
    out["bare_step_rtf_cpu"] = round(n * m.opt.timestep / max(time.thread_time() - c0, 1e-9), 1)
    if video:
        with tempfile.TemporaryDirectory() as tmp:
            run = execute(pick, t1, q1, g1, video_path=os.path.join(tmp, "pick.mp4"), fps=30)
        out["video_640x480_ms_per_frame"] = round(1000 * run.render_seconds / max(run.video_frames, 1), 1)
        out["video_frames"] = run.video_frames
    try:
        out["load_average_1min"] = round(os.getloadavg()[0], 2)
        out["cpus"] = os.cpu_count()
    except OSError:
        pass
    if not quiet:
        for task in ("pick_place", "box_open"):
            r = out[task]
            print(f"{task:10s}  {r['sim_seconds']:5.2f} s simulated  real-time factor {r['rtf_wall']:6.1f}x wall, "
                  f"{r['rtf_cpu']:6.1f}x CPU  (target {TARGET_RTF:.0f}x)  verdict {'success' if r['success'] else 'FAIL'}")
        print(f"bare mj_step          real-time factor {out['bare_step_rtf_wall']:6.1f}x wall, "
              f"{out['bare_step_rtf_cpu']:6.1f}x CPU")
        if video:
            print(f"video 640x480, shadows off: {out['video_640x480_ms_per_frame']} ms per frame")
        if "load_average_1min" in out:
            print(f"load average {out['load_average_1min']} on {out['cpus']} CPUs")
    return out


if __name__ == "__main__":
    bench_sim()
