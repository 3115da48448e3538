"""The shape of ``app/ui``: its import graph has no cycle, panels never import the page, and the one viser
adapter (:mod:`app.ui.batching`) still finds the viser internals it is written against."""

from __future__ import annotations

import ast
from pathlib import Path

UI = Path(__file__).resolve().parents[1] / "app" / "ui"


def _module(path: Path) -> str:
    return "app.ui" if path.name == "__init__.py" else f"app.ui.{path.stem}"


def import_graph(root: Path = UI) -> dict[str, set[str]]:
    """module -> the ``app.ui`` modules it imports, at any depth of its code (function-level and
    ``TYPE_CHECKING`` imports count: they are edges a reader follows too)."""
    mods = {_module(p): p for p in root.glob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for n in names:
                if n in mods and n != m:
                    graph[m].add(n)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_find_cycle_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"b"}}) is None


def test_app_ui_import_graph_has_no_cycle():
    graph = import_graph()
    assert len(graph) >= 15 and "app.ui.studio_page" in graph
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_panels_never_import_the_page_and_the_page_imports_every_panel():
    graph = import_graph()
    panels = {m for m in graph if m.endswith("_panel") or m == "app.ui.panel"}
    assert len(panels) >= 10
    for m in panels:
        assert "app.ui.studio_page" not in graph[m], f"{m} imports the page; give it what it needs in PageContext"
    assert {m for m in panels if m != "app.ui.panel"} <= graph["app.ui.studio_page"]


def test_panels_reach_the_page_only_through_the_context():
    """No panel reads ``self.page`` (the page class): only ``self.ctx`` (app.ui.context.PageContext)."""
    for p in UI.glob("*_panel.py"):
        assert "self.page" not in p.read_text(), f"{p.name} reaches into the page; use self.ctx"


def test_the_page_satisfies_the_context_protocol():
    from app.ui.context import PageContext
    from app.ui.studio_page import StudioPage

    wanted = {n for n in dir(PageContext) if not n.startswith("_")} | set(PageContext.__annotations__)
    missing = [n for n in wanted if not hasattr(StudioPage, n) and n not in ("server", "controller", "worker",
                                                                              "frame", "playing", "timings",
                                                                              "stopped")]
    assert not missing, missing


def test_the_viser_adapter_finds_the_internals_it_is_written_against():
    """app/ui/batching.py is the page's one adapter over viser internals: this fails when a viser upgrade
    moves them (the adapter then falls back to plain atomic batches; update it and this test)."""
    import contextlib
    import io

    import viser

    from app.ui.batching import missing_internals

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        assert missing_internals(server) == []
        assert missing_internals(object()) == ["ViserServer._websock_server"]
    finally:
        server.stop()
