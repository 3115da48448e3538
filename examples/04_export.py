"""04 - export the plan: CSV (time s, joint positions rad, gripper 0..1), a ROS JointTrajectory YAML and a
standalone 3D replay (one HTML file that opens from disk without a server).

``studio.exports`` writes each file atomically and returns what it wrote. The plan can also come back from
its JSON (``studio export --plan plan.json``): exports work from the plan alone where they can.

    python examples/04_export.py [BUNDLE] [--out FOLDER]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import studio
from _demo import OUT, demo_bundle

parser = argparse.ArgumentParser(description="export a demonstration's plan")
parser.add_argument("bundle", nargs="?", help="bundle folder (default: a rendered demo)")
parser.add_argument("--out", default=str(OUT / "export"), help="folder for the exports")
args = parser.parse_args()
out = Path(args.out)
bundle = studio.open_bundle(demo_bundle([args.bundle] if args.bundle else []))
ext = studio.extract(bundle)
plan = studio.plan(bundle, ext)
for fmt, name in (("csv", "plan.csv"), ("ros", "plan.yaml"), ("json", "plan.json"), ("html", "replay.html")):
    info = studio.export(plan, fmt, out / name, bundle=bundle if fmt == "html" else None, extraction=ext)
    print(f"wrote {info['path']} ({info['bytes']} bytes)")
