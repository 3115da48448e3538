"""Shared by the examples: the demonstration to use (the folder given on the command line, else a short
synthetic pick-and-place rendered once into the checkout's ``out/examples/pick``)."""

from __future__ import annotations

import sys
from pathlib import Path


OUT = Path(__file__).resolve().parents[1] / "out" / "examples"   # ignored by git, whatever the working folder


def demo_bundle(argv: list[str] | None = None) -> Path:
    """The bundle folder of ``argv[0]`` (first command-line argument), else a rendered 60-frame demo."""
    args = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("--")]
    if args:
        return Path(args[0])
    path = OUT / "pick"
    if not (path / "meta.json").is_file():
        from studio.synth import generate

        print(f"rendering a synthetic demonstration into {path} (once, ~20 s) ...", flush=True)
        generate("pick_place", path, seed=3, frames=60)
    return path
