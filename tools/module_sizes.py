"""Module sizes and the largest functions of packages, as a Markdown table (docs/architecture.md holds it).

    python tools/module_sizes.py studio/pipeline studio/service studio/io/bundle

Per module: lines, the longest function (lines, from ``def`` to its last line) and the most complex one
(cyclomatic complexity as ruff's mccabe check counts it). Reads the source only; nothing is imported.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path


def _functions(tree: ast.AST):
    """(qualified name, lines) of every function and method of a module."""
    out = []

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((prefix + child.name, child.end_lineno - child.lineno + 1))
                walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
    walk(tree, "")
    return out


def _complexity(paths: list[Path]) -> dict[tuple[str, str], int]:
    """(file, function name) -> cyclomatic complexity, from ruff's C901 at threshold 0."""
    ruff = Path(sys.executable).with_name("ruff")
    res = subprocess.run([str(ruff), "check", "--select", "C901", "--config", "lint.mccabe.max-complexity=0",
                          "--output-format", "json", "--exit-zero", *map(str, paths)], capture_output=True, text=True)
    out = {}
    for d in json.loads(res.stdout or "[]"):
        m = re.match(r"`(.+)` is too complex \((\d+) > 0\)", d["message"])
        if m:
            key = (str(Path(d["filename"]).resolve()), m.group(1))
            out[key] = max(out.get(key, 0), int(m.group(2)))
    return out


def table(folders: list[str]) -> str:
    files = sorted(p for f in folders for p in (Path(f).rglob("*.py") if Path(f).is_dir() else [Path(f)]))
    cx = _complexity(files)
    rows = ["| module | lines | longest function (lines) | most complex function (complexity) |",
            "|---|---:|---|---|"]
    for p in files:
        text = p.read_text()
        fns = _functions(ast.parse(text))
        longest = max(fns, key=lambda f: f[1], default=None)
        comp = [(name, c) for (file, name), c in cx.items() if file == str(p.resolve())]
        worst = max(comp, key=lambda f: f[1], default=None)
        rows.append(f"| `{p.as_posix()}` | {len(text.splitlines())} | "
                    + (f"`{longest[0]}` ({longest[1]})" if longest else "–") + " | "
                    + (f"`{worst[0]}` ({worst[1]})" if worst else "–") + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(table(sys.argv[1:] or ["studio/pipeline", "studio/service", "studio/io/bundle"]))
