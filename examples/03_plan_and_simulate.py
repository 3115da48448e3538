"""03 - plan the robot motion and simulate it in MuJoCo.

``studio.planning.plan`` retargets the demonstration (pre-grasp, approach, follow, release), solves IK (placo),
plans the free-space motions (OMPL) and times them; its validity report lists each problem with the frame,
the cause and the fix. ``studio.sim.demo`` executes the plan on the object estimated from the depth and
judges it (lifted? placed where the human put it?). Plan settings are a dict of
:class:`studio.planning.plan.PlanSettings` fields: the robot, its base on the table (x m, y m, yaw deg), the speed.

    python examples/03_plan_and_simulate.py [BUNDLE]
"""

from __future__ import annotations

import studio
from _demo import demo_bundle

bundle = studio.open_bundle(demo_bundle())
ext = studio.extract(bundle)
plan = studio.plan(bundle, ext, {"robot": "panda", "speed": 0.5})
print(f"{plan.robot}: {len(plan.times)} samples over {plan.times[-1]:.1f} s; valid: {plan.valid}")
for p in plan.validity["problems"][:5]:
    print(f"  - {p['kind']} at frame {p['frame']}: {p['cause']}; fix: {p['fix']}")
verdict = studio.simulate(bundle, ext, plan)
print("simulated:", "success" if verdict["success"] else "failure", "-", "; ".join(verdict["reasons"][:3]))
