"""The front door: ``import studio`` gives the documented names, stays light, and the README's Python
example runs as written (on the shared synthetic demonstration)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                          env={"PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin"}).stdout


def test_front_door_names_and_all():
    import studio

    assert set(studio.__all__) >= {"open_bundle", "Settings", "extract", "plan", "simulate", "export", "StudioError"}
    for name in studio.__all__:
        assert getattr(studio, name) is not None
    from studio.errors import StudioError
    from studio.settings import Settings

    assert studio.StudioError is StudioError and studio.Settings is Settings
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        studio.nope  # noqa: B018


def test_import_studio_is_light():
    """``import studio`` loads none of the heavy libraries (they come on first use of a name)."""
    out = _run("import sys, studio; print(sorted(m for m in ('numpy', 'cv2', 'mujoco', 'pydantic', 'studio.io') "
               "if m in sys.modules))")
    assert out.strip() == "[]"


@pytest.mark.parametrize("first", ["import studio.planning.plan", "from studio.planning.plan import PlanSettings",
                                   "import studio.exports, studio.sim.demo", "import studio"])
def test_front_door_functions_whatever_was_imported_first(first):
    """``studio.plan``/``simulate``/``export`` are the front-door functions in any import order: no module
    shares their names (the modules are ``studio.planning``, ``studio.sim.demo``, ``studio.exports``)."""
    out = _run(f"{first}\nimport types, studio, studio.exports, studio.planning, studio.sim.demo\n"
               "print(*(type(getattr(studio, n)).__name__ for n in ('plan', 'simulate', 'export')), "
               "studio.planning.PlanSettings.__name__, hasattr(studio.exports, 'write_export'))")
    assert out.split() == ["function", "function", "function", "PlanSettings", "True"]


def test_front_door_bad_plan_settings_name_the_field(synth_bundle):
    import studio

    with pytest.raises(studio.StudioError, match=r"invalid plan settings \(speed: .*\); see studio.planning.plan.PlanSettings"):
        studio.plan(synth_bundle, None, {"speed": 3.0})


def _readme_python_example() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README.md has no ```python block"
    return blocks[0]


@pytest.mark.slow
def test_readme_python_example_runs(synth_bundle, tmp_path, monkeypatch, capsys):
    """The README's example, with only its paths pointed at the test's demonstration and a temp folder;
    it uses nothing but the front door."""
    code = _readme_python_example()
    used = set(re.findall(r"\bstudio\.(\w+)", code))
    import studio

    assert used <= set(studio.__all__), f"README example reaches past the front door: {used - set(studio.__all__)}"
    assert re.findall(r"^(?:import|from) .*", code, re.M) == ["import studio"]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").mkdir()
    code = code.replace('"out/pick"', repr(str(synth_bundle)))
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.split()
    assert (tmp_path / "out" / "pick-plan.csv").read_text().startswith("time")
    assert printed[-2] in ("True", "False") and printed[-1] in ("True", "False")
