"""Synthetic RGB-D demonstrations with exact ground truth, rendered with MuJoCo.

``generate(task, out, seed=...)`` writes a bundle; ``TASKS`` names the tasks: ``pick_place`` (a green
plush toy moved across the table), ``box_open`` (a hinged lid opened past 90 degrees by its handle) and
``tongs`` (AprilTag-carrying kitchen tongs picking up a tagged cube, DeepClaw 2.0 layout).
"""

from studio.synth.render import generate
from studio.synth.tasks import TASKS

__all__ = ["TASKS", "generate"]
