"""A dataset: a folder of demonstrations, found and grouped by task before any heavy work.

A dataset folder holds, one per entry (sorted by name, which is also the demo id):

- a bundle folder (``meta.json`` inside, see :mod:`studio.io.bundle`),
- a session folder of a session store (``bundle/`` and ``annotations.json`` inside, see
  :mod:`studio.session`): the user's corrections (contact windows, boxes, camera, grasps, robot, speed,
  settings) are inputs of its job, so a correction made in the studio counts in the next batch,
- a recording (``.bag``, ``.mcap`` or a ROS 2 bag folder with ``metadata.yaml``), imported by its job.

A session store (``studio serve --sessions DIR``) is therefore itself a dataset. Entries starting with
``.`` or ``_`` are ignored. Nothing here decodes frames: :func:`scan_dataset` reads meta files only, so a
broken bundle becomes its demo's error (reported in its summary row), never an exception for the batch.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from studio.errors import StudioError

RECORDING_SUFFIXES = (".bag", ".mcap")
_ID_BAD = re.compile(r"[^A-Za-z0-9_-]+")


class DatasetError(StudioError):
    """A dataset folder is missing, empty or cannot be used as asked."""


@dataclass(frozen=True)
class Demo:
    """One demonstration of a dataset: where it is, what it is, and its task (None when unknown)."""

    id: str
    path: Path
    kind: Literal["bundle", "session", "recording"]
    task: str | None
    problem: str | None = None      # why it cannot be processed (one line with the fix), found while scanning

    @property
    def bundle_path(self) -> Path:
        return self.path / "bundle" if self.kind == "session" else self.path


@dataclass
class Dataset:
    """The demos of a dataset folder (sorted by id) and the dataset-level warnings."""

    root: Path
    demos: list[Demo]
    warnings: list[str] = field(default_factory=list)

    def tasks(self) -> dict[str, list[str]]:
        """Demo ids per task (``"unknown"`` for demos whose meta.json names none)."""
        out: dict[str, list[str]] = {}
        for d in self.demos:
            out.setdefault(d.task or "unknown", []).append(d.id)
        return dict(sorted(out.items()))

    def select(self, task: str | None) -> list[Demo]:
        """The demos of ``task``; with None, all of them when they share one task, else a DatasetError."""
        tasks = self.tasks()
        if task is None:
            if len(tasks) > 1:
                listing = ", ".join(f"{t} ({len(ids)})" for t, ids in tasks.items())
                raise DatasetError(f"{self.root}: the dataset mixes tasks {listing}; choose one with --task")
            return list(self.demos)
        picked = [d for d in self.demos if (d.task or "unknown") == task]
        if not picked:
            raise DatasetError(f"{self.root}: no demo has task {task!r}; the tasks are {', '.join(tasks) or 'none'}")
        return picked


def demo_id(name: str) -> str:
    """A safe id from an entry name (extension dropped, anything but letters, digits, '-' and '_' -> '_')."""
    stem = name[: -len(Path(name).suffix)] if Path(name).suffix.lower() in RECORDING_SUFFIXES else name
    return _ID_BAD.sub("_", stem).strip("_")[:64] or "demo"


def _meta_task(bundle: Path) -> tuple[str | None, str | None]:
    """(task named by meta.json, problem) without opening the frames."""
    try:
        meta = json.loads((bundle / "meta.json").read_text())
    except (OSError, ValueError) as e:
        return None, f"{bundle / 'meta.json'}: unreadable ({e}); rewrite it (see 'studio info')"
    if not isinstance(meta, dict):
        return None, f"{bundle / 'meta.json'}: not a JSON object; rewrite it (see 'studio info')"
    task = meta.get("task")
    return (task if isinstance(task, str) and task else None), None


def _classify(p: Path) -> Demo | None:
    did = demo_id(p.name)
    if p.is_file():
        if p.suffix.lower() in RECORDING_SUFFIXES:
            return Demo(did, p, "recording", None)
        return None
    if (p / "bundle").is_dir() and (p / "bundle" / "meta.json").exists():
        task, problem = _meta_task(p / "bundle")
        return Demo(did, p, "session", task, problem)
    if (p / "meta.json").exists():
        task, problem = _meta_task(p)
        return Demo(did, p, "bundle", task, problem)
    if (p / "metadata.yaml").exists():
        return Demo(did, p, "recording", None)
    if p.is_dir() and (any((p / sub).is_dir() for sub in ("color", "depth")) or (p / "color.mp4").exists()):
        return Demo(did, p, "bundle", None, f"{p}: a bundle folder without meta.json; add it (see the README's "
                                             "bundle contract) or remove the folder")
    return None


def scan_dataset(root: str | Path) -> Dataset:
    """The demos of the dataset folder ``root`` (see the module docstring).

    Raises :class:`DatasetError` when ``root`` is not a folder or holds no demonstration at all; a demo
    that is broken is kept with its ``problem`` set. Two entries that map to one id get suffixes.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such folder; give a folder of bundles, sessions or recordings")
    demos: list[Demo] = []
    seen: set[str] = set()
    for p in sorted(root.iterdir()):
        if p.name.startswith((".", "_")):
            continue
        d = _classify(p)
        if d is None:
            continue
        did, k = d.id, 2
        while did in seen:
            did, k = f"{d.id}-{k}", k + 1
        seen.add(did)
        demos.append(Demo(did, d.path, d.kind, d.task, d.problem))
    if not demos:
        raise DatasetError(f"{root}: holds no demonstration (bundle folders with meta.json, session folders, "
                           ".bag/.mcap recordings); add some, e.g. with 'studio synth TASK --out {root}/demo-0'")
    ds = Dataset(root, demos)
    tasks = ds.tasks()
    if len(tasks) > 1:
        listing = ", ".join(f"{t} ({len(ids)})" for t, ids in tasks.items())
        ds.warnings.append(f"the dataset mixes tasks: {listing}; statistics are per task, and 'studio generalize' "
                           "needs --task")
    return ds
