"""Serving the generalisation view on its own viser server (``studio generalize DATASET --view``)."""

from __future__ import annotations

import contextlib
import io
import time

from app.generalize.page import GeneralizeView
from studio.dataset.generalize import DemoPath, GeneralizeSettings


def start_generalize(demos: list[DemoPath], settings: GeneralizeSettings | None = None, task: str | None = None,
                     host: str = "127.0.0.1", port: int = 8090, notes: list[str] | None = None):
    """(viser server, :class:`GeneralizeView`) started on ``host``; viser moves to the next free port when
    ``port`` is taken (read ``server.get_port()``). Stop with :func:`stop_generalize`."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):        # viser prints its own banner; the caller prints the URL
        server = viser.ViserServer(host=host, port=port, label="studio: generalisation", verbose=False)
    return server, GeneralizeView(server, demos, settings, task, notes)


def stop_generalize(server, view: GeneralizeView) -> None:
    """Join the fitting thread, then stop viser."""
    view.close()
    server.stop()


def serve_generalize(demos: list[DemoPath], settings: GeneralizeSettings | None = None, task: str | None = None,
                     host: str = "127.0.0.1", port: int = 8090, notes: list[str] | None = None) -> None:
    """Serve the view until Ctrl-C."""
    server, view = start_generalize(demos, settings, task, host, port, notes)
    print(f"generalisation view: http://{host}:{server.get_port()}/  (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\nstopping…", flush=True)
    finally:
        stop_generalize(server, view)
