"""The wide synthetic distribution: what one seed varies, and the named conditions a bench groups by.

``studio synth TASK --wide`` draws a :class:`Conditions` per seed (object size relative to the hand,
shape and colour, camera elevation / azimuth / distance / field of view, approach side, interaction,
second idle hand, distractors, sleeve, lighting, depth noise and holes, and for ``box_open`` the box's
size, handle place, position and height). ``--condition small_object,steep_camera`` forces named
conditions (:data:`CONDITIONS`). The draw depends only on (task, seed, forced names), never on the default
distribution's random stream, so the default seeds render exactly as before.

Seeds: :data:`TUNING_SEEDS` are for tuning rules and thresholds, :data:`TEST_SEEDS` are only for the
figures (``studio bench perception --wide``); the two ranges are disjoint.

Units: metres, degrees (``*_deg``), colours RGB 0..255.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from studio.errors import SettingsError

TUNING_SEEDS = range(1000, 1200)
TEST_SEEDS = range(2000, 2200)
WIDE_TASKS = ("pick_place", "box_open")
SHAPES = ("toy", "cup", "cube", "bottle")
HAND_LENGTH_M = 0.19     # wrist to fingertip of the synthetic hand at scale 1 (studio.synth.hand)


@dataclass(frozen=True)
class Conditions:
    """Everything the wide distribution draws for one demonstration (see the module docstring)."""

    task: str
    seed: int
    size_ratio: float = 0.8           # object's largest extent / hand length
    shape: str = "toy"
    colour: str = "any"               # any | skin | table: a hue family chosen to confuse colour cues
    object_rgb: tuple[float, float, float] = (80.0, 170.0, 60.0)
    elevation_deg: float = 50.0       # camera above the table plane, 90 = top-down
    azimuth_deg: float = 0.0          # 0 = camera on the -y side looking along +y
    distance_m: float = 0.8           # camera to the workspace centre (grown when the scene would not fit)
    fovy_deg: float = 47.0
    approach: str = "right"           # left | right | front, as the camera sees it
    interaction: str = "grasp"        # grasp | push | pass
    motion: str = "lift"              # lift | slide (a grasp that slides the object along the table)
    idle_hand: bool = False
    distractors: int = 0
    sleeve_rgb: tuple[float, float, float] | None = None
    light: str = "normal"             # dim | normal | bright
    depth_noise: float = 1.0          # multiplier of the RealSense-like noise level
    depth_holes: float = 1.0          # multiplier of the missing-depth blobs
    box_size_m: tuple[float, float, float] = (0.22, 0.17, 0.1)
    handle_frac: float = 0.85         # handle place along the lid, from the hinge (0) to the free edge (1)
    box_riser_m: float = 0.0          # the box stands on a block this high
    forced: tuple[str, ...] = field(default_factory=tuple)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["forced"] = list(self.forced)
        d["names"] = self.names()
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @property
    def side_deg(self) -> float:
        """How far the camera is turned to either side (|azimuth|, degrees)."""
        return abs(self.azimuth_deg)

    @classmethod
    def from_json(cls, d: dict) -> "Conditions":
        """The conditions :meth:`to_json` wrote (``names`` is recomputed, so renamed conditions apply)."""
        fields = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()
                  if k in cls.__dataclass_fields__}
        return cls(**fields)

    def names(self) -> list[str]:
        """The named conditions this draw falls into (what the bench groups by)."""
        out = [n for n, c in CONDITIONS.items() if c.tasks_ok(self.task) and c.holds(self)]
        return out


@dataclass(frozen=True)
class _Cond:
    """A named condition: ``field`` lies in [lo, hi) (numbers) or equals ``value``."""

    field: str
    lo: float | None = None
    hi: float | None = None
    value: Any = None
    tasks: tuple[str, ...] = WIDE_TASKS
    help: str = ""

    def holds(self, c: Conditions) -> bool:
        v = getattr(c, self.field)
        if self.value is not None:
            return v == self.value
        if self.lo is None:
            return v is not None and v is not False     # "present" (a sleeve colour, ...)
        return self.lo <= float(v) < self.hi

    def tasks_ok(self, task: str) -> bool:
        return task in self.tasks

    def force(self, c: Conditions, rng: np.random.Generator) -> Conditions:
        if self.value is not None:
            return replace(c, **{self.field: self.value})
        return replace(c, **{self.field: float(rng.uniform(self.lo, self.hi))})


PICK = ("pick_place",)
BOX = ("box_open",)
CONDITIONS: dict[str, _Cond] = {
    "small_object": _Cond("size_ratio", 0.3, 0.55, tasks=PICK, help="object 0.3-0.55 x the hand's length"),
    "large_object": _Cond("size_ratio", 1.0, 1.5001, tasks=PICK, help="object 1.0-1.5 x the hand's length"),
    **{s: _Cond("shape", value=s, tasks=PICK, help=f"the object is a {s}") for s in SHAPES},
    "skin_colour": _Cond("colour", value="skin", tasks=PICK, help="object coloured like skin"),
    "table_colour": _Cond("colour", value="table", tasks=PICK, help="object coloured like the table"),
    "low_camera": _Cond("elevation_deg", 15, 30, help="camera 15-30 deg above the table"),
    "steep_camera": _Cond("elevation_deg", 65, 85.001, help="camera 65-85 deg above the table"),
    "side_camera": _Cond("side_deg", 40, 70.001, help="camera turned 40-70 deg to either side"),
    "near_camera": _Cond("distance_m", 0.5, 0.7, help="camera 0.5-0.7 m away"),
    "far_camera": _Cond("distance_m", 1.15, 1.5001, help="camera 1.15-1.5 m away"),
    "wide_fov": _Cond("fovy_deg", 58, 65.001, help="vertical field of view 58-65 deg"),
    "approach_left": _Cond("approach", value="left", help="the hand comes from the left of the image"),
    "approach_right": _Cond("approach", value="right", help="the hand comes from the right of the image"),
    "approach_front": _Cond("approach", value="front", help="the hand comes from behind the object, facing the camera"),
    "grasp": _Cond("interaction", value="grasp", help="the object is grasped and moved"),
    "push": _Cond("interaction", value="push", tasks=PICK, help="the object is pushed along the table, not grasped"),
    "pass": _Cond("interaction", value="pass", tasks=PICK, help="the hand passes over the object without touching"),
    "slide": _Cond("motion", value="slide", tasks=PICK, help="grasped and slid along the table, not lifted"),
    "idle_hand": _Cond("idle_hand", value=True, help="a second hand rests on the table"),
    "distractor": _Cond("distractors", 1, 3, help="one or two other objects on the table"),
    "sleeve": _Cond("sleeve_rgb", help="a coloured sleeve over the forearm"),
    "dim_light": _Cond("light", value="dim", help="dim lighting"),
    "bright_light": _Cond("light", value="bright", help="bright lighting"),
    "noisy_depth": _Cond("depth_noise", 1.6, 2.6, help="depth noise 1.6-2.6 x the default"),
    "depth_holes": _Cond("depth_holes", 3.0, 6.0, help="3-6 x the default missing-depth blobs"),
    "box_raised": _Cond("box_riser_m", 0.05, 0.15, tasks=BOX, help="the box stands on a 5-15 cm block"),
    "handle_near_hinge": _Cond("handle_frac", 0.45, 0.65, tasks=BOX, help="handle 45-65 % along the lid"),
}


# Colour families (RGB 0..255). Skin-like and table-like on purpose: colour must not decide what is the object.
_SKIN = np.array([[236, 200, 175], [224, 172, 140], [198, 134, 98], [160, 104, 72]], float)
_TABLE = np.array([[150, 105, 65], [175, 125, 80], [125, 85, 50]], float)


def _hue_rgb(rng: np.random.Generator) -> tuple[float, float, float]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(float(rng.uniform(0, 1)), float(rng.uniform(0.35, 0.95)), float(rng.uniform(0.35, 0.95)))
    return (round(255 * r, 1), round(255 * g, 1), round(255 * b, 1))


def draw(task: str, seed: int, force: list[str] | tuple[str, ...] = ()) -> Conditions:
    """The conditions of the wide demonstration ``task`` / ``seed``, with the named ``force`` conditions imposed.

    Raises :class:`SettingsError` for a task without a wide distribution, an unknown condition, one that does
    not apply to the task, or two that contradict each other.
    """
    if task not in WIDE_TASKS:
        raise SettingsError(f"the wide distribution covers {', '.join(WIDE_TASKS)}, not {task!r}; "
                            "drop --wide/--condition for this task")
    force = tuple(dict.fromkeys(n.strip() for n in force if n.strip()))
    for n in force:
        if n not in CONDITIONS:
            raise SettingsError(f"unknown condition {n!r}; choose from {', '.join(CONDITIONS)}")
        if not CONDITIONS[n].tasks_ok(task):
            raise SettingsError(f"condition {n!r} does not apply to {task}; it is for {', '.join(CONDITIONS[n].tasks)}")
    c = _draw_free(task, seed, np.random.default_rng([seed, WIDE_TASKS.index(task), 12]))
    frng = np.random.default_rng([seed, WIDE_TASKS.index(task), 13])
    for n in force:
        c = _impose(c, n, frng)
    for n in force:
        if not CONDITIONS[n].holds(c):
            raise SettingsError(f"conditions {', '.join(force)} contradict each other ({n!r} cannot hold); "
                                "force at most one of each kind")
    if c.interaction != "grasp" and c.motion == "slide":
        if "slide" in force:
            raise SettingsError("condition 'slide' is a grasp; it cannot be combined with 'push' or 'pass'")
        c = replace(c, motion="lift")
    return replace(c, forced=force)


def _impose(c: Conditions, name: str, rng: np.random.Generator) -> Conditions:
    """``c`` changed so that condition ``name`` holds (its quantity redrawn inside the condition's range)."""
    if name == "sleeve":
        return replace(c, sleeve_rgb=_hue_rgb(rng))
    if name == "distractor":
        return replace(c, distractors=int(rng.integers(1, 3)))
    if name == "side_camera":
        return replace(c, azimuth_deg=float(rng.choice([-1, 1]) * rng.uniform(40, 70)))
    if name in ("skin_colour", "table_colour"):
        fam = _SKIN if name == "skin_colour" else _TABLE
        rgb = fam[rng.integers(len(fam))] * rng.uniform(0.92, 1.06)
        return replace(c, colour=CONDITIONS[name].value, object_rgb=tuple(float(v) for v in rgb.round(1)))
    return CONDITIONS[name].force(c, rng)


def _draw_free(task: str, seed: int, rng: np.random.Generator) -> Conditions:
    """Every varied quantity drawn independently (the unforced distribution)."""
    u = rng.uniform
    colour = str(rng.choice(["any", "any", "any", "skin", "table"]))
    if colour == "skin":
        rgb = _SKIN[rng.integers(len(_SKIN))] * u(0.92, 1.06)
    elif colour == "table":
        rgb = _TABLE[rng.integers(len(_TABLE))] * u(0.92, 1.06)
    else:
        rgb = np.array(_hue_rgb(rng))
    interaction = str(rng.choice(["grasp"] * 6 + ["push", "pass"])) if task == "pick_place" else "grasp"
    return Conditions(
        task=task, seed=seed,
        size_ratio=round(float(u(0.3, 1.5)), 4),
        shape=str(rng.choice(SHAPES)),
        colour=colour, object_rgb=tuple(float(v) for v in np.round(rgb, 1)),
        elevation_deg=round(float(u(15, 85)), 3),
        azimuth_deg=round(float(u(-70, 70)), 3),
        distance_m=round(float(u(0.5, 1.5)), 4),
        fovy_deg=round(float(u(40, 65)), 3),
        approach=str(rng.choice(["left", "right", "front"])),
        interaction=interaction,
        motion="slide" if interaction == "grasp" and u() < 0.2 else "lift",
        idle_hand=bool(u() < 0.3),
        distractors=int(rng.choice([0, 0, 1, 2])),
        sleeve_rgb=_hue_rgb(rng) if u() < 0.5 else None,
        light=str(rng.choice(["dim", "normal", "normal", "bright"])),
        depth_noise=round(float(u(0.7, 1.3) if u() < 0.7 else u(1.6, 2.6)), 3),
        depth_holes=round(float(u(0.7, 1.5) if u() < 0.7 else u(3.0, 6.0)), 3),
        box_size_m=(round(float(u(0.14, 0.32)), 4), round(float(u(0.12, 0.24)), 4), round(float(u(0.06, 0.16)), 4)),
        handle_frac=round(float(u(0.45, 0.92)), 3),
        box_riser_m=round(float(u(0.05, 0.15)), 4) if u() < 0.35 else 0.0,
    )


def parse_names(text: str | None) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]`` (the CLI's ``--condition``)."""
    return [n.strip() for n in (text or "").split(",") if n.strip()]
