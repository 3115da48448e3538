"""``bench_ui()``: how fast the studio feels in a browser (headless Chromium, software WebGL).

Measured on a 300-frame (10 s at 30 fps) synthetic pick-and-place, after one extraction has filled the
session's stage cache (as it is after the first opening):

* ``open_s``: from asking the studio to show the demonstration (``POST /api/sessions/{id}/open``, what the
  landing page's Open button does) and loading the page, to the page connected with its controls and the
  video frame of that demonstration showing. Target <= 3 s.
* ``first_3d_s``: from loading the page to the first 3D frame drawn (SwiftShader renders WebGL on the CPU).
* ``edit_to_screen_ms``: from typing a new threshold into its number box (Enter) to the page showing the
  result of that edit (the status line naming the new result's version): saved, re-extracted (the
  detectors come from the stage cache; only the contact stage and what follows re-run), drawn. p95 and
  median. Target p95 <= 500 ms.

Medians of several runs. ``python -m app.bench_ui [--runs N] [--edits N] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
CACHE = Path(__file__).resolve().parents[1] / "build" / "bench-cache"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bundle(frames: int, seed: int = 0) -> Path:
    """The synthetic demonstration, rendered once into ``build/bench-cache`` (deterministic)."""
    from studio.io import open_bundle
    from studio.synth import generate

    path = CACHE / f"pick_place-s{seed}-f{frames}"
    if path.is_dir():
        try:
            open_bundle(path).close()
            return path
        except Exception:
            shutil.rmtree(path, ignore_errors=True)
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = CACHE / f".{path.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    generate("pick_place", tmp, seed=seed, frames=frames)
    tmp.rename(path)
    return path


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.01)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")


def _canvas_drawn(page) -> bool:
    import cv2

    try:
        png = page.screenshot(clip={"x": 250, "y": 150, "width": 500, "height": 500}, timeout=15000)
    except Exception:
        return False
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img is not None and float(img.std()) > 8.0 and len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 20


READY_JS = """(n) => {
  const t = document.body.innerText;
  const img = [...document.querySelectorAll("img[src^='blob:']")].some(i => i.complete && i.naturalWidth > 300);
  const undo = [...document.querySelectorAll("button")].some(b => b.innerText.trim() === "Undo");
  return img && undo && t.includes("/ " + n) && t.includes("Frame");
}"""


def _p95(xs: list[float]) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), 95))


def bench_ui(frames: int = 300, runs: int = 5, edits: int = 20, verbose: bool = True) -> dict:
    """Run the measurements described in the module docstring; return the figures (seconds / ms)."""
    import httpx
    from playwright.sync_api import sync_playwright

    from app.serve import start
    from studio.session import SessionStore

    def say(*a):
        if verbose:
            print(*a, flush=True)

    t0 = time.monotonic()
    src = _bundle(frames)
    small = _bundle(30)
    say(f"bundles ready ({time.monotonic() - t0:.1f} s)")
    root = Path(tempfile.mkdtemp(prefix="studio-bench-ui-"))
    out: dict = {"frames": frames}
    try:
        store = SessionStore(root / "sessions")
        store.create_from_bundle_folder("demo", src)
        store.create_from_bundle_folder("small", small)
        t = time.perf_counter()
        store.extract("demo")  # the first opening fills the stage cache; this is what later openings find
        out["first_extraction_s"] = round(time.perf_counter() - t, 2)
        say(f"first extraction (detectors on {frames} frames): {out['first_extraction_s']} s")
        run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False, session_id="small")
        ctl = run.controller
        try:
            assert ctl.wait_result(timeout=120) is not None
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                # -- opening -----------------------------------------------------------------
                opens, first3d, connects = [], [], []
                for k in range(runs):
                    httpx.post(f"{run.url}api/sessions/small/open", timeout=30)
                    _wait(lambda: ctl.session is not None and ctl.session.id == "small", 30, "the small session")
                    run.page.wait_idle(60)
                    page = browser.new_page(viewport={"width": 1440, "height": 1000})
                    t = time.monotonic()
                    httpx.post(f"{run.url}api/sessions/demo/open", timeout=30)
                    page.goto(run.viser_url)
                    _wait(lambda: len(run.viser_server.get_clients()) > 0, 30, "the browser to connect")
                    connects.append(time.monotonic() - t)
                    page.wait_for_function(READY_JS, arg=frames - 1, timeout=60000, polling=20)
                    opens.append(time.monotonic() - t)
                    if k < min(runs, 3):
                        # a screenshot under software WebGL can take seconds: count from when the successful
                        # one was asked for (the frame was drawn by then)
                        end = time.monotonic() + 90
                        while True:
                            ts = time.monotonic()
                            if _canvas_drawn(page):
                                first3d.append(ts - t)
                                break
                            if ts > end:
                                raise TimeoutError("no 3D frame after 90 s")
                            time.sleep(0.05)
                    say(f"open run {k + 1}: connected {connects[-1]:.2f} s, controls + video {opens[-1]:.2f} s"
                        + (f", first 3D frame {first3d[-1]:.2f} s" if len(first3d) == k + 1 else ""))
                    if k < runs - 1:
                        page.close()
                out["connected_s"] = round(statistics.median(connects), 2)
                out["open_s"] = round(statistics.median(opens), 2)
                out["open_runs_s"] = [round(x, 2) for x in opens]
                out["first_3d_s"] = round(statistics.median(first3d), 2)
                out["first_3d_runs_s"] = [round(x, 2) for x in first3d]
                # -- edits -------------------------------------------------------------------
                assert ctl.wait_result(timeout=120) is not None and run.page.wait_idle(60)
                page.get_by_text("Detection settings", exact=True).first.click()
                time.sleep(0.5)
                row = page.locator("div.mantine-Flex-root",
                                   has=page.locator("label", has_text="Threshold"))
                box = row.locator("input.mantine-NumberInput-input").last
                lat, server = [], []
                for k in range(edits):
                    value = (0.32, 0.36, 0.40, 0.44)[k % 4] + 0.005 * (k // 4)
                    v = store.annotations("demo")["version"] + 1
                    t = time.monotonic()
                    box.fill(f"{value:.3f}")
                    box.press("Enter")
                    page.wait_for_function("(v) => document.body.innerText.includes('result v' + v + ' ')", arg=v,
                                           timeout=30000, polling=5)
                    lat.append((time.monotonic() - t) * 1000)
                    r = ctl.result
                    server.append({k2: r.timings.get(k2) for k2 in ("pipeline", "extract", "edit_to_view")})
                    run.page.wait_idle(10)
                    time.sleep(0.15)
                out["edit_to_screen_ms_p95"] = round(_p95(lat), 1)
                out["edit_to_screen_ms_median"] = round(statistics.median(lat), 1)
                out["edit_to_screen_ms"] = [round(x, 1) for x in lat]
                out["server_pipeline_ms_median"] = round(statistics.median(s["pipeline"] or 0 for s in server), 1)
                out["server_edit_to_view_ms_median"] = round(statistics.median(s["edit_to_view"] or 0 for s in server), 1)
                out["dropped_results"] = ctl.dropped
                say(f"edit -> screen: median {out['edit_to_screen_ms_median']} ms, p95 {out['edit_to_screen_ms_p95']} ms "
                    f"(server: pipeline {out['server_pipeline_ms_median']} ms, edit -> views "
                    f"{out['server_edit_to_view_ms_median']} ms)")
                browser.close()
        finally:
            run.stop()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    try:
        import os

        out["load_average"] = [round(x, 1) for x in os.getloadavg()]
    except OSError:
        pass
    out["targets"] = {"open_s": 3.0, "edit_to_screen_ms_p95": 500.0}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--edits", type=int, default=20)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    a = ap.parse_args(argv)
    res = bench_ui(frames=a.frames, runs=a.runs, edits=a.edits)
    print(json.dumps(res, indent=2))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
