"""The numbered examples run as a user runs them (``python examples/NN_*.py BUNDLE``), each on the shared
synthetic demonstration, and print what their docstrings say they show."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))


def _run(script: Path, *args: str, timeout: float = 600) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl", "STUDIO_WORKERS": "0"}
    proc = subprocess.run([sys.executable, script.name, *args], cwd=script.parent, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_the_examples_are_numbered_and_documented():
    assert [p.name[:2] for p in EXAMPLES] == ["01", "02", "03", "04", "05"]
    for p in EXAMPLES:
        doc = ast.get_docstring(ast.parse(p.read_text()))
        assert doc and doc.startswith(p.name[:2] + " - ") and f"examples/{p.name}" in doc, p.name


def test_01_open_bundle(synth_bundle):
    out = _run(EXAMPLES[0], str(synth_bundle))
    assert "60 frames at 30.0 fps, 640x480 px" in out and "a bad bundle says: no/such/bundle: no such folder" in out


def test_02_extract(synth_bundle):
    out = _run(EXAMPLES[1], str(synth_bundle))
    assert "contact windows (inclusive frames): [[" in out and "grasp point in window" in out


@pytest.mark.slow
def test_03_plan_and_simulate(synth_bundle):
    out = _run(EXAMPLES[2], str(synth_bundle))
    assert "panda:" in out and "valid:" in out and "simulated: " in out


@pytest.mark.slow
def test_04_export(synth_bundle, tmp_path):
    out = _run(EXAMPLES[3], str(synth_bundle), "--out", str(tmp_path))
    assert (tmp_path / "plan.csv").read_text().startswith("time")
    assert "joint_names" in (tmp_path / "plan.yaml").read_text()
    assert (tmp_path / "replay.html").stat().st_size > 10_000 and out.count("wrote ") == 4


def test_05_custom_page_serves_and_exits(synth_bundle):
    out = _run(EXAMPLES[4], str(synth_bundle), "--test", timeout=300)
    assert "page answers: 200" in out
