"""The studio page as the browser gets it at ``/studio``: viser's own built client plus the page's script.

viser's client is one self-contained HTML file inside the installed package
(``viser/client/build/index.html``: every script and style inline), and it connects to the websocket
named by its ``?websocket=ws://host:port`` parameter (viser's documented way to serve the client from
elsewhere). So the FastAPI app serves that file unchanged except for one added
``<script src="/static/studio-page.js">`` before ``</head>``: the keys (:mod:`app.ui.keys`), and
``?session=ID&frame=N`` (the page opens that session at that frame). Nothing of viser is patched: the
script only listens to the document and calls the studio's own routes (``/api/page/...``).

``tests/test_page_keys.py`` fails when a viser upgrade moves or reshapes the built client.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from studio.errors import StudioError

SHIM_SRC = "/static/studio-page.js"
SHIM_TAG = f'<script src="{SHIM_SRC}"></script>'
TOKEN_ATTR = "data-studio-tab"   # the attribute naming a tab's token in its GUI (app/ui/tabs.py), read by the script


def token_html(token: str) -> str:
    """The invisible element of a tab's own GUI that names the tab's token for the page's script."""
    return f'<span {TOKEN_ATTR}="{token}" style="display:none"></span>'


class ClientPageError(StudioError):
    """viser's built client is not where this viser version keeps it."""


def viser_client_path() -> Path:
    """Where the installed viser keeps its built, self-contained client."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


@lru_cache(maxsize=2)
def _studio_html(path: str, mtime_ns: int) -> str:
    html = Path(path).read_text(encoding="utf-8")
    if "</head>" not in html:
        raise ClientPageError(f"{path} has no </head>: this viser's client is laid out differently; open the 3D "
                              "view on viser's own port instead, and update app/ui/client_page.py")
    return html.replace("</head>", SHIM_TAG + "</head>", 1)


def studio_client_html() -> str:
    """viser's client HTML with the studio's script added (cached while the file is unchanged)."""
    path = viser_client_path()
    if not path.is_file():
        raise ClientPageError(f"viser's built client is missing ({path}); reinstall viser (pinned in "
                              "constraints.txt) or open the 3D view on viser's own port")
    return _studio_html(str(path), path.stat().st_mtime_ns)


def websocket_url(host: str, viser_port: int) -> str:
    """The ``?websocket=`` value for viser on ``host:viser_port``."""
    return f"ws://{host}:{int(viser_port)}"
