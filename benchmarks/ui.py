"""``bench_ui()``: how fast the studio feels in a browser (headless Chromium, software WebGL).

Measured on a 300-frame (10 s at 30 fps) synthetic pick-and-place, after one extraction has filled the
session's stage cache (as it is after the first opening):

* ``open_s``: from loading the landing page's link to the demonstration in a new tab (``/studio?session=ID``,
  what its Open button does; with software WebGL, ``fixedDpr=0.6``), to the tab connected with its own page
  (built for it, app/ui/tabs.py), its controls and the video frame of that demonstration showing. Target <= 3 s.
* ``first_3d_s``: from loading the page to the first 3D frame drawn (SwiftShader renders WebGL on the CPU).
* ``edit_to_screen_ms``: from typing a new threshold into its number box (the input event) to the page
  showing the result of that edit (the status line naming the new result's version), all timed in the
  page's own clock: saved, re-extracted (the detectors come from the stage cache; only the contact stage
  and what follows re-run), sent, applied to the page, and painted (the second animation frame after the
  text entered the page, i.e. the frame that painted it has been produced). p95 and median. Target p95 <= 500 ms.
* ``grasp_edit_to_plan_ms``: the same from typing a new grasp offset (the Grasp panel's "Offset from
  contact" z) to the page showing the new plan (the grasp panel naming the plan of the edit's annotations
  version): saved, extraction from the cache, re-planned with the user grasp, drawn. Target p95 <= 500 ms.
  ``*_dom_ms``: the same up to the text entering the page (before its paint). ``*_with_3d_ms``: up to
  both that text and the 3D changes sent with it (the plan's path, the robot, the gizmo) painted (the
  second animation frame after the first scene batch that followed the text); the targets are judged on these.

(Timing in the page matters under software WebGL: each 3D frame takes 100-250 ms of the page's main thread
and Chromium runs frames back to back while the scene settles, so a poll from outside the page, such as
Playwright's ``wait_for_function``, is answered several frames after the text is there.)
* ``playback_start_ms``: from clicking "Play robot" to the page's robot-time slider moving (the robot and
  the object posed from the MuJoCo run); ``playback_start_server_ms``: from the press reaching the server to
  the first pose sent. Target <= 1000 ms.

Medians of several runs. ``python -m benchmarks.ui [--runs N] [--edits N] [--trace] [--json FILE]`` (``--trace``: also the viser
messages each edit makes the server send, per type: count and kB per edit); the CLI runs
:func:`main` as ``studio bench ui``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import statistics
import tempfile
import threading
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


# In-page timing (page clock, ms): the last input event, when the awaited text entered the document, and when
# the second animation frame after that began (the frame painting the text has then been produced).
TIMING_INIT_JS = """
window.__bench = {want: null, input: null, seen: null, painted: null, textAt: null, sceneAt: null, scenePainted: null};
document.addEventListener('input', () => { window.__bench.input = performance.now(); }, true);
const __benchAfterTwoFrames = (key) => {
  let k = 0;
  const f = () => { if (++k >= 2) window.__bench[key] = performance.now(); else requestAnimationFrame(f); };
  requestAnimationFrame(f);
};
const __benchCheck = () => {
  const b = window.__bench;
  if (b.want === null || b.seen !== null || !document.body) return;
  if (!new RegExp(b.want).test(document.body.textContent)) return;
  b.seen = performance.now();
  __benchAfterTwoFrames('painted');
};
document.addEventListener('DOMContentLoaded', () => new MutationObserver(__benchCheck).observe(
  document.body, {subtree: true, childList: true, characterData: true}));
// the batches viser's worker hands to the page: when the one carrying the awaited text came, and the first
// batch with 3D scene changes after it (applied at the start of the next 3D frame)
const __BenchWorker = window.Worker;
window.Worker = class extends __BenchWorker {
  constructor(...a) {
    super(...a);
    this.addEventListener('message', (e) => {
      const d = e.data, b = window.__bench;
      if (!d || d.type !== 'message_batch' || b.want === null) return;
      const re = new RegExp(b.want);
      if (b.textAt === null && d.messages.some(m => m.type === 'GuiUpdateMessage' && m.updates &&
          Object.values(m.updates).some(x => typeof x === 'string' && re.test(x)))) b.textAt = performance.now();
      if (b.textAt !== null && b.sceneAt === null && d.messages.some(m => !m.type.startsWith('Gui'))) {
        b.sceneAt = performance.now();
        __benchAfterTwoFrames('scenePainted');
      }
    });
  }
};
"""
ARM_JS = ("(re) => { Object.assign(window.__bench, {want: re, input: null, seen: null, painted: null, textAt: null, "
          "sceneAt: null, scenePainted: null}); }")
PAINTED_JS = "() => window.__bench.painted !== null"


def _latency_figures(name: str, dom_name: str, painted: list[float], dom: list[float], with_3d: list[float]) -> dict:
    """p95 and median (ms) of the edits' input -> text painted (``name``, with the list), -> painted with its
    3D changes (``name_with_3d``) and -> text in the document (``dom_name``)."""
    out = {f"{name}_ms": [round(x, 1) for x in painted]}
    for key, xs in ((name, painted), (f"{name}_with_3d", with_3d), (dom_name, dom)):
        out[f"{key}_ms_p95"] = round(_p95(xs), 1)
        out[f"{key}_ms_median"] = round(statistics.median(xs), 1)
    return out


def _timed_edit(page, pattern: str, act, timeout_ms: float = 60000) -> tuple[float, float, float | None]:
    """``act()`` (an edit typed into the page), then wait until text matching ``pattern`` is painted;
    returns (input -> painted, input -> in the document, input -> painted with the 3D changes sent after
    that text, or None when none came within 0.6 s: the edit changed nothing in 3D) in ms of the page's clock."""
    page.evaluate(ARM_JS, pattern)
    act()
    page.wait_for_function(PAINTED_JS, timeout=timeout_ms, polling=20)
    try:
        page.wait_for_function("() => window.__bench.sceneAt === null ? performance.now() - window.__bench.painted "
                               "> 600 : window.__bench.scenePainted !== null", timeout=10000, polling=20)
    except Exception:
        pass
    b = page.evaluate("() => window.__bench")
    if b["input"] is None:
        raise RuntimeError("the edit fired no input event in the page")
    with_3d = None if b["scenePainted"] is None else max(b["painted"], b["scenePainted"]) - b["input"]
    return b["painted"] - b["input"], b["seen"] - b["input"], with_3d


class MessageTrace:
    """Every viser message queued by the server (time, type, scene node / GUI element, bytes on the wire
    before compression), for finding what an edit re-sends. ``start()`` / ``stop()`` patch and restore
    the websocket server's ``queue_message``; ``since(t)`` summarises the messages queued after ``t``."""

    def __init__(self, viser_server):
        self.ws = viser_server._websock_server
        self.log: list[tuple[float, str, str, int, str]] = []
        self._orig = None

    def start(self) -> None:
        import msgspec

        orig = self._orig = self.ws.queue_message

        def queue(message):
            try:
                bufs: list = []
                d = message.as_serializable_dict(bufs)
                n = len(msgspec.msgpack.encode(d)) + sum(b.nbytes for b in bufs)
            except Exception:
                d, n = {}, -1
            who = str(d.get("name") or d.get("uuid") or d.get("label") or d.get("id") or "")
            self.log.append((time.monotonic(), type(message).__name__, who, n, threading.current_thread().name))
            orig(message)

        self.ws.queue_message = queue

    def stop(self) -> None:
        if self._orig is not None:
            self.ws.queue_message = self._orig
            self._orig = None

    def summary(self, t0: float, t1: float, edits: int) -> dict[str, list[float]]:
        """Per message type queued in [t0, t1]: [messages per edit, kB per edit]."""
        agg: dict[str, list[float]] = {}
        for x in self.log:
            if t0 <= x[0] <= t1:
                a = agg.setdefault(x[1], [0.0, 0.0])
                a[0] += 1.0
                a[1] += max(x[3], 0) / 1024.0
        n = max(1, edits)
        return {k: [round(c / n, 1), round(b / n, 1)] for k, (c, b) in sorted(agg.items(), key=lambda kv: -kv[1][1])}

    def since(self, t: float, until: float | None = None) -> list[tuple[float, str, str, int, str]]:
        return [(round((x[0] - t) * 1000, 1),) + x[1:] for x in self.log if x[0] >= t and (until is None or x[0] <= until)]


def _p95(xs: list[float]) -> float:
    return float(np.percentile(np.asarray(xs, dtype=float), 95))


def bench_ui(frames: int = 300, runs: int = 5, edits: int = 20, verbose: bool = True, trace: bool = False) -> dict:
    """Run the measurements described in the module docstring; return the figures (seconds / ms)."""
    from urllib.parse import urljoin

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
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                # the studio's address as the landing page gives it to this browser (software WebGL: the 3D
                # view at a lower resolution, see static/index.html)
                lp = browser.new_page()
                lp.goto(run.url)
                lp.wait_for_function("() => viserWs !== null", timeout=30000)   # (static/index.html)
                studio_url = urljoin(run.url, lp.evaluate("() => studioUrl('demo')"))   # (a relative link)
                out["studio_url_query"] = studio_url.split("?", 1)[1] if "?" in studio_url else ""
                lp.close()
                say(f"studio address from the landing page: {studio_url}")
                # -- opening -----------------------------------------------------------------
                opens, first3d, connects = [], [], []
                for k in range(runs):   # each run a new tab: its own page, opening the demo from its link
                    page = browser.new_page(viewport={"width": 1440, "height": 1000})
                    page.add_init_script(TIMING_INIT_JS)
                    opened = run.pages.opened
                    t = time.monotonic()
                    page.goto(studio_url)
                    _wait(lambda: run.pages.opened > opened, 30, "the tab's page")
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
                # -- edits (in the last tab) ----------------------------------------------------
                pg = run.page_for(page.get_attribute("[data-studio-tab]", "data-studio-tab"))
                ctl = pg.controller
                assert ctl.wait_result(timeout=120) is not None and pg.wait_idle(60)
                page.get_by_text("Detection settings", exact=True).first.click()
                time.sleep(0.5)
                row = page.locator("div.mantine-Flex-root",
                                   has=page.locator("label", has_text="Threshold"))
                box = row.locator("input.mantine-NumberInput-input").last
                tracer = MessageTrace(run.viser_server) if trace else None
                if tracer is not None:
                    tracer.start()
                t_edits = time.monotonic()
                lat, lat_dom, lat_3d, server = [], [], [], []
                for k in range(edits):
                    value = (0.32, 0.36, 0.40, 0.44)[k % 4] + 0.005 * (k // 4)
                    v = store.annotations("demo")["version"] + 1

                    def act():
                        box.fill(f"{value:.3f}")
                        box.press("Enter")

                    painted, dom, with_3d = _timed_edit(page, f"result v{v} ", act, 30000)
                    lat.append(painted)
                    lat_dom.append(dom)
                    lat_3d.append(with_3d if with_3d is not None else painted)
                    r = ctl.result
                    server.append({k2: r.timings.get(k2) for k2 in ("pipeline", "extract", "edit_to_view")})
                    pg.wait_idle(10)
                    time.sleep(0.15)
                out.update(_latency_figures("edit_to_screen", "edit_to_dom", lat, lat_dom, lat_3d))
                out["server_pipeline_ms_median"] = round(statistics.median(s["pipeline"] or 0 for s in server), 1)
                out["server_edit_to_view_ms_median"] = round(statistics.median(s["edit_to_view"] or 0 for s in server), 1)
                out["dropped_results"] = ctl.dropped
                if tracer is not None:
                    out["messages_per_threshold_edit"] = tracer.summary(t_edits, time.monotonic(), edits)
                say(f"edit -> screen: median {out['edit_to_screen_ms_median']} ms, p95 {out['edit_to_screen_ms_p95']} ms; "
                    f"with its 3D changes drawn: median {out['edit_to_screen_with_3d_ms_median']} ms, p95 "
                    f"{out['edit_to_screen_with_3d_ms_p95']} ms (server: pipeline {out['server_pipeline_ms_median']} ms, edit -> views "
                    f"{out['server_edit_to_view_ms_median']} ms)")
                t_grasp = time.monotonic()
                out.update(_bench_grasp(page, pg, store, edits, say))
                if tracer is not None:
                    out["messages_per_grasp_edit"] = tracer.summary(t_grasp, time.monotonic(), edits)
                    tracer.stop()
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
    out["targets"] = {"open_s": 3.0, "edit_to_screen_with_3d_ms_p95": 500.0, "grasp_edit_to_plan_with_3d_ms_p95": 500.0,
                      "playback_start_ms": 1000.0}
    return out


SLIDER_MOVED_JS = """() => {
  const row = [...document.querySelectorAll("div.mantine-Flex-root")].find(
      r => [...r.querySelectorAll("label")].some(l => l.innerText.trim() === "Robot time"));
  const box = row && row.querySelector("input.mantine-NumberInput-input");
  return !!box && parseFloat(box.value) > 0;
}"""


def _bench_grasp(page, pg, store, edits: int, say) -> dict:
    """Grasp edit -> new plan on screen in the tab whose page is ``pg``, and the start of the simulation
    playback (see the module doc)."""
    ctl, out = pg.controller, {}
    # back to the detected contact windows of the default threshold (the threshold edits above end where
    # the demonstration may have no contact at all)
    new = pg.store.patch("demo", {"settings": {"perception": {"contact": {"threshold": None}}}},
                          label="bench: threshold back")
    if ctl.wait_result(version=new["version"], timeout=60) is None:
        r = ctl.result
        raise TimeoutError(f"no result for v{new['version']} after 60 s (shown: v{r.version if r else None}, "
                           f"busy {ctl.busy}, UI jobs pending {ctl.ui.pending_any()})")
    assert pg.plan_stages.wait_idle(120) and pg.wait_idle(60)
    _wait(lambda: pg.grasp.pose is not None and pg.grasp.contact is not None, 60, "the grasp gizmo")
    row = page.locator("div.mantine-Flex-root", has=page.locator("label", has_text="Offset from contact"))
    box = row.locator("input.mantine-NumberInput-input").nth(2)
    z0 = float(pg.grasp.pose[2, 3] - pg.grasp.contact[2])
    lat, lat_dom, lat_3d, server, arrive = [], [], [], [], []
    for k in range(edits):
        z = z0 + 0.004 * (1 + k % 5) + 0.0005 * (k // 5)  # new values: a cached plan would not count
        v = store.annotations("demo")["version"] + 1
        t = time.monotonic()

        def act():
            box.fill(f"{z:.4f}", force=True)
            box.press("Enter")

        try:
            painted, dom, with_3d = _timed_edit(page, f"plan of v{v}(?![0-9])", act)
        except Exception:
            raise TimeoutError(f"the page never showed the plan of v{v} (annotations at "
                               f"v{store.annotations('demo')['version']}); the grasp panel says: "
                               f"{pg.grasp.info.content!r}") from None
        lat.append(painted)
        lat_dom.append(dom)
        lat_3d.append(with_3d if with_3d is not None else painted)
        r = ctl.result
        server.append(r.timings.get("edit_to_plan") or 0.0)
        if pg.grasp.edit_at is not None:
            arrive.append((pg.grasp.edit_at - t) * 1000)
        pg.plan_stages.wait_idle(30)
        pg.wait_idle(10)
        time.sleep(0.15)
    out.update(_latency_figures("grasp_edit_to_plan", "grasp_edit_to_dom", lat, lat_dom, lat_3d))
    out["server_edit_to_plan_ms_median"] = round(statistics.median(server), 1)
    out["server_edit_to_plan_ms_p95"] = round(_p95(server), 1)
    out["typed_to_server_ms_median"] = round(statistics.median(arrive), 1) if arrive else None
    say(f"grasp edit -> plan on screen: median {out['grasp_edit_to_plan_ms_median']} ms, p95 "
        f"{out['grasp_edit_to_plan_ms_p95']} ms; with its 3D changes drawn: median "
        f"{out['grasp_edit_to_plan_with_3d_ms_median']} ms, p95 {out['grasp_edit_to_plan_with_3d_ms_p95']} ms (typing reaches the server after {out['typed_to_server_ms_median']} ms; "
        f"server: edit -> plan drawn median {out['server_edit_to_plan_ms_median']} ms, p95 "
        f"{out['server_edit_to_plan_ms_p95']} ms)")
    pp = pg.plan_panel
    _wait(lambda: pp.playback is not None, 60, "the simulation record")
    starts, server_starts = [], []
    for k in range(3):
        pp.time.value = 0.0
        time.sleep(0.3)
        t = time.monotonic()
        page.get_by_role("button", name="Play robot", exact=True).click(force=True)
        page.wait_for_function(SLIDER_MOVED_JS, timeout=30000, polling=5)
        starts.append((time.monotonic() - t) * 1000)
        _wait(lambda: pp.first_played_at is not None, 10, "the first pose")
        server_starts.append((pp.first_played_at - pp.play_started_at) * 1000)
        time.sleep(0.5)
        page.get_by_role("button", name="Pause robot", exact=True).click(force=True)
        _wait(lambda: not pp.playing, 10, "the pause")
    out["playback_start_ms"] = round(statistics.median(starts), 1)
    out["playback_start_runs_ms"] = [round(x, 1) for x in starts]
    out["playback_start_server_ms"] = round(statistics.median(server_starts), 1)
    say(f"playback start: {out['playback_start_ms']} ms from the click to the slider moving on the page "
        f"(server: {out['playback_start_server_ms']} ms from the press to the first pose)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="studio bench ui", description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--edits", type=int, default=20)
    ap.add_argument("--trace", action="store_true",
                    help="also count the viser messages (and their bytes) each edit makes the server send")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    a = ap.parse_args(argv)
    res = bench_ui(frames=a.frames, runs=a.runs, edits=a.edits, trace=a.trace)
    print(json.dumps(res, indent=2))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
