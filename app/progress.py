"""Progress bars for long CLI work (rich). The library reports progress through plain callbacks."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Callable, Iterator


@contextmanager
def progress_bar(label: str, total: int | None) -> Iterator[Callable[..., None]]:
    """Yield ``advance(n=1)``; draws a bar on a terminal, stays silent otherwise (CI logs)."""
    if not sys.stderr.isatty():
        yield lambda *a, **k: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  transient=True) as prog:
        task = prog.add_task(label, total=total)

        def advance(*_a, n: int = 1, **_k) -> None:
            prog.advance(task, n)

        yield advance
