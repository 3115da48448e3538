"""Independent tabs in headless Chromium: each tab is its own page (app/ui/tabs.py), with its own session and
frame from its own link; stepping one tab moves no other; tabs on one session share its saved edits (the
store); a closed tab's page is closed and its threads end. Also what a tab costs in memory (printed; the
figure is in docs/page.md). Screenshots: ``test-artifacts/tabs_a.png``, ``tabs_b.png``."""

from __future__ import annotations

import re
import threading

import pytest

from tests.test_browser import ARGS, ARTIFACTS, CHROMIUM, _free_port, _wait, tab_page

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")]


def rss_mb(kind: str = "VmRSS") -> float:
    """This process's resident memory (MB, /proc/self/status: VmRSS, or RssAnon / RssFile)."""
    text = open("/proc/self/status").read()
    return int(re.search(kind + r":\s+(\d+) kB", text).group(1)) / 1024


def page_threads() -> int:
    """Threads of studio pages alive in this process (the pages' UI, save, compute, plan, player threads)."""
    return sum(t.name.startswith("studio-") and t.name != "studio-uvicorn" for t in threading.enumerate())


def shown(p, session: str, frame: int) -> bool:
    return p.session_id == session and p.frame == frame and p.rendered_frame == frame


@pytest.fixture(scope="module")
def studio(tmp_path_factory, synth_bundle):
    from app.serve import start
    from studio.session import SessionStore

    root = tmp_path_factory.mktemp("browser-tabs")
    store = SessionStore(root / "sessions")
    for sid in ("pick", "other"):
        store.create_from_bundle_folder(sid, synth_bundle)
        store.extraction(sid)        # the stage caches filled: a tab opens from them
    run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False)
    yield run
    run.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def test_two_tabs_are_two_pages(studio, browser):
    run = studio
    threads0, rss0 = page_threads(), rss_mb()
    a = browser.new_page(viewport={"width": 1200, "height": 900})
    b = browser.new_page(viewport={"width": 1200, "height": 900})
    a.goto(run.studio_url("pick", frame=10, fixedDpr=0.6))
    b.goto(run.studio_url("other", frame=40, fixedDpr=0.6))
    pa, pb = tab_page(run, a), tab_page(run, b)
    assert pa is not pb and pa.controller is not pb.controller and pa.server is not pb.server
    from app.ui.batching import missing_internals

    assert missing_internals(pa.server) == []   # a tab's updates are sent GUI first too (app/ui/batching.py)
    _wait(lambda: shown(pa, "pick", 10), 90, f"tab A at pick/10 (at {pa.session_id}/{pa.frame})")
    _wait(lambda: shown(pb, "other", 40), 90, f"tab B at other/40 (at {pb.session_id}/{pb.frame})")
    assert run.pages.wait_count(2, 10)

    # stepping one tab moves only that tab (keys carry the tab's token)
    for key, want in (("ArrowRight", 11), ("ArrowRight", 12), ("Shift+ArrowRight", 22)):
        a.keyboard.press(key)
        _wait(lambda w=want: shown(pa, "pick", w), 30, f"{key} in tab A -> frame {want} (at {pa.frame})")
        assert shown(pb, "other", 40), f"tab B moved with tab A: {pb.session_id}/{pb.frame}"
    b.keyboard.press("ArrowLeft")
    _wait(lambda: shown(pb, "other", 39), 30, f"ArrowLeft in tab B -> 39 (at {pb.frame})")
    assert shown(pa, "pick", 22)
    # each tab's own GUI shows its own frame (the Frame slider's number box)
    for page, want in ((a, "22"), (b, "39")):
        page.wait_for_function(
            """(w) => [...document.querySelectorAll('input.mantine-NumberInput-input')].some(e => e.value === w)""",
            arg=want, timeout=30000)
    a.bring_to_front()
    a.screenshot(path=str(ARTIFACTS / "tabs_a.png"))
    b.bring_to_front()
    b.screenshot(path=str(ARTIFACTS / "tabs_b.png"))
    # playback in one tab, the other still
    a.keyboard.press("Space")
    _wait(lambda: pa.playing and pa.frame > 24, 30, "tab A to play")
    assert not pb.playing and pb.frame == 39
    a.keyboard.press("Space")
    _wait(lambda: not pa.playing, 20, "tab A to pause")

    # a third tab on tab A's session: a correction saved in A is in C (live, and after a reload)
    assert pa.wait_idle(60) and pb.wait_idle(60) and pa.plan_stages.wait_idle(120) and pb.plan_stages.wait_idle(120)
    rss2, anon2 = rss_mb(), rss_mb("RssAnon")
    reused = run.pages.plan_workers.reused
    c = browser.new_page(viewport={"width": 1200, "height": 900})
    c.goto(run.studio_url("pick", frame=5, fixedDpr=0.6))
    pc = tab_page(run, c)
    _wait(lambda: shown(pc, "pick", 5), 90, f"tab C at pick/5 (at {pc.session_id}/{pc.frame})")
    # tab A planned and simulated this session's inputs already: tab C takes that work, computes nothing
    _wait(lambda: pc.plan_panel.plan is not None and pc.plan_panel.playback is not None, 120, "tab C's plan")
    assert run.pages.plan_workers.reused >= reused + 2, "tab C planned or simulated again"
    assert pc.plan_panel.plan is pa.plan_panel.plan
    v0 = run.store.annotations("pick")["version"]
    a.keyboard.press("]")   # the selected window ends at tab A's frame: one saved edit of the session
    _wait(lambda: run.store.annotations("pick")["version"] > v0, 30, "tab A's edit to be saved")
    ann = run.store.annotations("pick")
    _wait(lambda: pc.session is not None and pc.session.ann["version"] == ann["version"], 30,
          "tab C to see tab A's edit")
    assert pb.session.ann["version"] == run.store.annotations("other")["version"]   # another session: untouched
    c.reload()
    pc2 = tab_page(run, c)
    assert pc2 is not pc
    _wait(lambda: shown(pc2, "pick", 5), 90, "the reloaded tab C at pick/5")
    assert pc2.session.ann["version"] == ann["version"] and pc2.session.ann.get("contact_windows") == \
        ann.get("contact_windows")
    _wait(lambda: pc.stopped.is_set(), 30, "the page of tab C before its reload to close")

    # memory: one page per tab (printed; docs/page.md): the first two tabs also load the planner, MuJoCo and
    # the robot models once; the third tab (on a session already shown) is what one more tab costs
    assert pc2.wait_idle(60) and pc2.plan_stages.wait_idle(120) and pc2.wait_idle(60)
    rss3, anon3 = rss_mb(), rss_mb("RssAnon")
    print(f"\nresident memory: {rss0:.0f} MB with no tab, {rss2:.0f} MB with 2 tabs, {rss3:.0f} MB with 3: "
          f"the third tab {rss3 - rss2:.0f} MB ({anon3 - anon2:.0f} MB of it anonymous, the rest mapped files); "
          f"{page_threads() - threads0} page threads")

    # closing tabs closes their pages: threads end, the registry forgets them
    for page in (b, c):
        page.close()
    assert run.pages.wait_count(1, 30), f"{len(run.pages.pages())} tabs still registered"
    _wait(lambda: pb.stopped.is_set() and pc2.stopped.is_set(), 30, "the closed tabs' pages to close")
    assert run.pages.pages() == [pa]
    a.close()
    assert run.pages.wait_count(0, 30)
    _wait(lambda: page_threads() <= threads0, 60, f"the pages' threads to end ({page_threads()} left)")
    assert run.pages.opened == 4 and run.pages.closed == 4
    print(f"resident memory after closing every tab: {rss_mb():.0f} MB")
