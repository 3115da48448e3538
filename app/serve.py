"""``studio serve``: the FastAPI app (landing page, REST) and the viser studio, side by side.

viser cannot be mounted inside FastAPI, so it gets its own port; uvicorn runs in a thread. Both bind
``host`` (127.0.0.1 by default: the studio is a local tool). :func:`start` brings everything up and returns
a handle (used by tests); :func:`serve` also prints the URLs and blocks until Ctrl-C.
"""

from __future__ import annotations

import contextlib
import io
import signal
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from studio.errors import StudioError
from studio.session import SessionStore

if TYPE_CHECKING:
    import fastapi
    import uvicorn
    import viser

    from app.ui.tabs import TabPages

SAMPLE_ID = "sample-pick-place"


class ServeError(StudioError):
    """The studio server cannot start (port in use, ...)."""


def ensure_sample(store: SessionStore, frames: int = 150, on_frame=None) -> str | None:
    """Create the sample session (a synthetic pick-and-place) when the store has no session at all.

    Returns the sample's id when it was created, else None.
    """
    if store.ids():
        return None
    store.create_generated(SAMPLE_ID, "pick_place", seed=0, frames=frames, on_frame=on_frame)
    return SAMPLE_ID


PAGE_WAIT_S = 60.0  # s :attr:`Running.page` waits for a browser tab to connect


@dataclass
class Running:
    """A started studio: the store, the viser server and its tabs' pages, and uvicorn in its thread.

    ``pages``: :class:`app.ui.tabs.TabPages`, one :class:`app.ui.studio_page.StudioPage` per browser tab (add
    a controller stage to every tab with ``pages.page_hooks``); :meth:`page_for` finds a tab's page by the
    token its page script shows (``document.documentElement.dataset.studioTab``).
    """

    store: SessionStore
    viser_server: viser.ViserServer
    pages: TabPages
    app: fastapi.FastAPI
    uvicorn_server: uvicorn.Server
    thread: threading.Thread
    host: str
    port: int
    viser_port: int

    @property
    def page(self):
        """The page of the most recently connected tab (waits up to :data:`PAGE_WAIT_S` for one); for one
        tab at a time. With several tabs use :meth:`page_for`."""
        p = self.pages.newest(PAGE_WAIT_S)
        if p is None:
            raise ServeError(f"no browser tab connected to the studio within {PAGE_WAIT_S:.0f} s; open {self.url}studio")
        return p

    def page_for(self, token: str):
        """The page of the tab whose token is ``token``."""
        return self.pages.page_for(token)

    @property
    def controller(self):
        """The newest tab's :class:`app.ui.controller.Controller`."""
        return self.page.controller

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def viser_url(self) -> str:
        return f"http://{self.host}:{self.viser_port}/"

    def studio_url(self, session: str | None = None, frame: int | None = None, **params) -> str:
        """The 3D studio with the page's keys (``/studio``), optionally at ``?session=ID&frame=N``."""
        from urllib.parse import urlencode

        q = {"websocket": f"ws://{self.host}:{self.viser_port}", **params}
        if session is not None:
            q["session"] = session
        if frame is not None:
            q["frame"] = int(frame)
        return f"{self.url}studio?{urlencode(q, safe=':/')}"

    def stop(self) -> None:
        """Shut down uvicorn, the page's threads and viser (idempotent)."""
        self.uvicorn_server.should_exit = True
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(10.0)
        self.pages.close()
        self.app.state.generalize.close()       # the generalisation view's fitting thread and viser server
        self.viser_server.stop()


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def start(sessions_dir: Path, host: str = "127.0.0.1", port: int = 8080, viser_port: int = 8081,
          sample: bool = True, session_id: str | None = None, startup_timeout: float = 15.0,
          limits=None, sample_frames: int = 150) -> Running:
    """Start viser and the FastAPI app; return once both accept connections.

    ``limits``: :class:`studio.session.UploadLimits` for uploads (default sizes when None). Each browser tab
    gets its own page (``running.pages``); ``session_id`` is the session a tab opens when its link names none.

    Raises :class:`ServeError` when ``port`` is taken (uvicorn exits silently on a busy port; its thread is
    watched). viser moves to the next free port by itself: read :attr:`Running.viser_port`.
    """
    import uvicorn
    import viser

    from app.api import create_app
    from app.ui.tabs import TabPages

    if not _port_free(host, port):
        raise ServeError(f"port {port} on {host} is in use (another 'studio serve'?); stop it or pass --port")
    store = SessionStore(sessions_dir)
    if sample and not store.ids():
        from app.progress import progress_bar

        with progress_bar("rendering the sample demonstration", total=sample_frames) as advance:
            ensure_sample(store, frames=sample_frames, on_frame=advance)
    with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own URL banner; we print ours
        server = viser.ViserServer(host=host, port=viser_port, label="studio", verbose=False)
    real_viser_port = int(server.get_port())
    pages = TabPages(server, store, session_id=session_id)
    app = create_app(store, pages, viser_port=real_viser_port, limits=limits)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="off")
    userver = uvicorn.Server(config)
    thread = threading.Thread(target=userver.run, name="studio-uvicorn", daemon=True)
    thread.start()
    end = time.monotonic() + startup_timeout
    while not userver.started:
        if not thread.is_alive() or time.monotonic() > end:
            pages.close()
            server.stop()
            userver.should_exit = True
            raise ServeError(f"the web server could not start on {host}:{port} (port in use or not allowed); "
                             "pass another --port")
        time.sleep(0.02)
    return Running(store=store, viser_server=server, pages=pages, app=app, uvicorn_server=userver, thread=thread,
                   host=host, port=port, viser_port=real_viser_port)


def serve(sessions_dir: Path, host: str = "127.0.0.1", port: int = 8080, viser_port: int = 8081,
          sample: bool = True) -> None:
    """Serve the studio until Ctrl-C (or SIGTERM), then shut both servers down."""
    run = start(Path(sessions_dir), host=host, port=port, viser_port=viser_port, sample=sample)
    if run.viser_port != viser_port:
        print(f"note: viser port {viser_port} was taken; the studio uses {run.viser_port}")
    print(f"studio:   {run.url}  (sessions, REST API at {run.url}api/sessions)")
    print(f"3D view:  {run.url}studio  (with the keys; viser alone at {run.viser_url})")
    print("Ctrl-C to stop.", flush=True)

    def _term(_sig, _frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)
    try:
        while run.thread.is_alive():
            time.sleep(0.25)
        print("studio serve: the web server stopped unexpectedly")
    except KeyboardInterrupt:
        print("\nstopping…", flush=True)
    finally:
        run.stop()
