// The studio page's script, added to viser's own client by the FastAPI app at /studio
// (app/ui/client_page.py). viser has no key events; this script listens to the document and calls the
// studio's documented routes; it patches nothing of viser.
//
//   keys (never while typing in an input, text area, select, editable element or on a focused slider):
//     space play/pause · left/right one frame · shift+left/right ten frames · [ ] the selected contact
//     window's start / end at this frame · ctrl+z undo · ctrl+shift+z (or ctrl+y) redo      -> POST /api/page/keys/{action}
//   ?session=ID&frame=N: open that session at that frame                                   -> POST /api/page/open
//   each tab is its own page (app/ui/tabs.py): the server puts the tab's token into the tab's own GUI
//   (<span data-studio-tab=TOKEN>); every call names it (?tab= / {"tab": ...}), so keys and links drive this
//   tab only. Once the token is there the script asks for this tab's link (also without ?session=: then the
//   tab opens its first session) and sets data-studio-tab on <html> (tests find the tab's page by it).
//   a refused link or key shows the server's one-line message in a small banner (#studio-page-message).
//
// The actions are the ones of app/ui/keys.py (ACTIONS); tests/test_page_keys.py checks both lists agree.
"use strict";
(function () {
  const ACTIONS = ["play", "prev", "next", "prev10", "next10", "window-start", "window-end", "undo", "redo"];

  function typing(el) {
    if (!el || el === document.body) return false;
    const tag = (el.tagName || "").toUpperCase();
    if (tag === "INPUT" || tag === "TEXTAREA" || tag === "SELECT" || el.isContentEditable) return true;
    const role = el.getAttribute && el.getAttribute("role");
    return role === "slider" || role === "textbox" || role === "combobox" || role === "spinbutton";
  }

  function actionFor(e) {
    const mod = e.ctrlKey || e.metaKey;
    if (mod && !e.altKey) {
      const k = (e.key || "").toLowerCase();
      if (k === "z") return e.shiftKey ? "redo" : "undo";
      if (k === "y" && !e.shiftKey) return "redo";
      return null;
    }
    if (e.altKey || mod) return null;
    if (e.key === " " || e.code === "Space") return e.repeat ? "" : "play";
    if (e.key === "ArrowLeft") return e.shiftKey ? "prev10" : "prev";
    if (e.key === "ArrowRight") return e.shiftKey ? "next10" : "next";
    if (e.key === "[") return e.repeat ? "" : "window-start";
    if (e.key === "]") return e.repeat ? "" : "window-end";
    return null;
  }

  // A refused link or key: its one-line message in a small banner of our own over the page (not a viser widget).
  function showMessage(text) {
    let box = document.getElementById("studio-page-message");
    if (!box) {
      box = document.createElement("div");
      box.id = "studio-page-message";
      box.setAttribute("role", "alert");
      box.style.cssText = "position:fixed;top:12px;left:50%;transform:translateX(-50%);z-index:100000;" +
        "max-width:60%;padding:8px 36px 8px 14px;border-radius:8px;background:#fff;color:#222;" +
        "border:2px solid #c83c32;font:14px/1.4 system-ui,sans-serif;box-shadow:0 2px 10px rgba(0,0,0,.2)";
      const close = document.createElement("button");
      close.textContent = "×";
      close.title = "dismiss";
      close.style.cssText = "position:absolute;right:6px;top:4px;border:0;background:none;font-size:18px;cursor:pointer";
      close.addEventListener("click", () => box.remove());
      box.append(document.createElement("span"), close);
      document.body.appendChild(box);
    }
    box.firstChild.textContent = text;
  }
  async function detail(r) {
    try { return (await r.json()).detail || `HTTP ${r.status}`; } catch (e) { return `HTTP ${r.status}`; }
  }

  // The tab's token, once the server has put it into this tab's GUI (a promise: keys pressed before wait).
  let tab = null;
  const tabReady = new Promise((resolve) => {
    function look() {
      const el = document.querySelector("[data-studio-tab]");
      if (!el) return false;
      tab = el.getAttribute("data-studio-tab");
      document.documentElement.dataset.studioTab = tab;
      resolve(tab);
      return true;
    }
    function watch() {
      if (look()) return;
      const obs = new MutationObserver(() => { if (look()) obs.disconnect(); });
      obs.observe(document.body, {childList: true, subtree: true});
    }
    if (document.body) watch(); else window.addEventListener("DOMContentLoaded", watch);
  });

  let swallowSpaceUp = false;
  let sent = 0;
  function send(action) {
    sent += 1;
    document.documentElement.dataset.studioKeysSent = String(sent);
    tabReady.then((t) => fetch(`/api/page/keys/${action}?tab=${encodeURIComponent(t)}`, {method: "POST"}))
      .then(async (r) => { if (!r.ok) showMessage(`Key not applied: ${await detail(r)}`); })
      .catch(() => showMessage("Key not applied: the studio server cannot be reached."));
  }

  window.addEventListener("keydown", (e) => {
    if (typing(e.target) || typing(document.activeElement)) return;
    const action = actionFor(e);
    if (action === null) return;
    e.preventDefault();          // no page scroll on space, no button press, no camera move on arrows
    e.stopPropagation();
    if (e.key === " ") swallowSpaceUp = true;
    if (action && ACTIONS.includes(action)) send(action);
  }, true);
  window.addEventListener("keyup", (e) => {
    if (e.key === " " && swallowSpaceUp) {   // a focused button would be pressed on space's keyup
      swallowSpaceUp = false;
      e.preventDefault();
      e.stopPropagation();
    }
  }, true);

  const q = new URLSearchParams(window.location.search);
  const session = q.get("session");
  const frame = q.get("frame");
  tabReady.then((t) => fetch("/api/page/open", {method: "POST", headers: {"content-type": "application/json"},
                                                body: JSON.stringify({tab: t, session: session, frame: frame})}))
    .then(async (r) => {
      document.documentElement.dataset.studioOpened = r.ok ? "ok" : "error";
      if (!r.ok) showMessage(`This link cannot be opened: ${await detail(r)}`);
    })
    .catch(() => showMessage("This link cannot be opened: the studio server cannot be reached."));
  document.documentElement.dataset.studioKeys = "ready";
})();
