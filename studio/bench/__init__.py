"""Benchmark commands (``studio bench WHAT``): each prints figures, medians over repeats."""

from __future__ import annotations


def run_bench(what: str, args) -> None:
    """Dispatch ``studio bench WHAT``."""
    if what == "synth":
        from studio.bench.synth import bench_synth

        bench_synth(repeats=args.repeats, frames=args.frames)
    else:  # argparse restricts the choices
        raise ValueError(what)
