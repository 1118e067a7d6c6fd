"""The inspector as its user feels it: from a click in Chromium to the page showing the result.

Debian's Chromium, driven by Playwright, opens the inspector on a sample log with all shipped
decoders. In the page, capturing listeners note the time of each pointer or key press, the time
each of the two view images (the camera mosaic and the BEV) has loaded a new picture, the arrival
of each 3D scene message and the end and draw counts of each WebGL frame of the 3D view. A
change's latency is from the press to the moment the page shows all of it: both images changed,
and the 3D view drew a frame with the change's scene messages applied. That is the first frame
after them whose draw counts (calls, triangles, points, lines) differ from the frame's before
them; when none of the next three differs, the second frame. New geometry is committed by React
after the frame that applied its messages, so that frame still draws the old scene and the next
the new one; a change of visibility shows in the first (docs/performance.md). Measured:

- a prior toggle (the *Query priors* checkbox; the backbone's output is cached),
- a layer change (a click on the *Decoder layer* slider's track, one block up or down), and the
  same by a key press on the slider (*layer change, keys*: viser's client also turns the 3D camera
  while an arrow key is down, so the page renders frames of its own first),
- a score-threshold change (a click on the *Score threshold* slider's track, one step up or down),
- the same toggle after the tab was left alone for 2 s (*prior toggle, idle*: the tab has staged the
  results one checkbox away by then, so that the toggle is a switch of visibility),
- a frame step to a frame not seen before (*next ▶*),
- a what-if edit (*Blank the depth map*, on and off);

then playback (*Play*) at 2 and 10 FPS over 30 frames: frames shown per second in the page,
and the server's counts of frames dropped to keep time and of frames drawn and sent per second;
and, with ``--long-log``, the server's RSS after playing a 200-frame log twice at 10 FPS.

usage: python bench/browser_latency.py [--log LOG] [--rounds N] [--long-log LOG] [--json OUT]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import numpy as np
from common import inspector_tab, rss_mb

from model.detector.zoo import SHIPPED

BUDGETS_MS = {
    "prior toggle": 100.0,
    "layer change": 100.0,
    "layer change, keys": None,
    "score threshold": 100.0,
    "prior toggle, idle": None,
    "frame step": 300.0,
    "what-if edit": None,
}
#: How long the idle toggles leave the tab alone before the press (the tab stages after 1 s).
IDLE_S = 2.0
#: The server's own record (ClientView.timings) of each change: its handling, drawing included.
SERVER_TIMING = {
    "prior toggle": "prior toggle",
    "layer change": "layer",
    "layer change, keys": "layer",
    "score threshold": "threshold",
    "prior toggle, idle": "prior toggle",
    "frame step": "frame",
    "what-if edit": "what-if",
}

#: In the page: press times, and per view image the times it got a new picture.
PROBE = """() => {
  window.__presses = [];
  window.__changes = [];
  for (const kind of ['pointerdown', 'keydown'])
    document.addEventListener(kind, () => window.__presses.push(performance.now()), true);
  const seen = new WeakMap();
  const note = (img) => {
    if (!img.src.startsWith('blob:') || img.naturalWidth === 0) return;
    if (seen.get(img) === img.src) return;
    seen.set(img, img.src);
    window.__changes.push([img.width > 0 && img.width === img.height ? 'bev' : 'cameras', performance.now()]);
  };
  // A picture counts once it has loaded (decoded), not when its URL is set.
  document.addEventListener('load', (e) => { if (e.target.tagName === 'IMG') note(e.target); }, true);
  // The 3D view: when scene (not GUI) messages reach the client's queue, and when frames end.
  window.__sceneMessages = [];
  window.__frames = [];
  const viewer = window.__viserMutable;
  const queue = viewer.messageQueue;
  const push = queue.push.bind(queue);
  queue.push = (...messages) => {
    for (const m of messages) if (!m.type.startsWith('Gui')) { window.__sceneMessages.push(performance.now()); break; }
    return push(...messages);
  };
  const scene = viewer.scene;
  const info = window.__viserTestpoints.rendererInfo;
  const after = scene.onAfterRender;
  scene.onAfterRender = function (...args) {
    const r = info.render;
    window.__frames.push([performance.now(), `${r.calls}/${r.triangles}/${r.points}/${r.lines}`]);
    if (after) after.apply(this, args);
  };
}"""

#: The page's time of the frame that shows the scene messages that arrived first after ``since``
#: (null while there is none yet), or -1 when none came within a second of the press: the first
#: frame after them whose draw counts differ from the frame's before them, or, when none of the
#: next three differs, the second (new geometry waits for a React commit after the first frame; a
#: visibility switch does not). The view images usually arrive before the scene's messages (the
#: server sends them first), so their absence is only concluded after that second.
SCENE_SHOWN = """(since) => {
  const first = window.__sceneMessages.find((t) => t > since);
  if (first === undefined) return performance.now() - since < 1000 ? null : -1;
  const before = window.__frames.filter(([t]) => t <= first);
  const frames = window.__frames.filter(([t]) => t > first);
  if (before.length) {
    const changed = frames.slice(0, 3).find(([, counts]) => counts !== before[before.length - 1][1]);
    if (changed) return changed[0];
  }
  // Wait for the frames that can tell (the client renders for 250 ms after a change).
  if (frames.length < 3 && before.length && performance.now() - first < 1000) return null;
  return frames.length >= 2 ? frames[1][0] : null;
}"""


def _wait_shown(page, since: float, timeout_s: float = 30.0) -> float | None:
    """Milliseconds from the press at ``since`` until both images changed after it and the 3D view
    drew the change (:data:`SCENE_SHOWN`; a change without scene messages: the images alone)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        changes = page.evaluate("() => window.__changes")
        after = {}
        for name, t in changes:
            if t > since and name not in after:
                after[name] = t
        if len(after) == 2:
            scene = page.evaluate(SCENE_SHOWN, since)
            if scene is not None:
                return max(*after.values(), scene) - since
        time.sleep(0.01)
    return None


def _press(page, action) -> float | None:
    """Do ``action`` and return its latency (ms), from the page's own press time."""
    before = page.evaluate("() => window.__presses.length")
    action()
    deadline = time.monotonic() + 10
    while page.evaluate("() => window.__presses.length") == before and time.monotonic() < deadline:
        time.sleep(0.005)
    since = page.evaluate(f"() => window.__presses[{before}]")
    return _wait_shown(page, since) if since is not None else None


def _settle(page, quiet_s: float = 0.4) -> None:
    """Wait until no image has changed for ``quiet_s``."""
    last = -1
    while True:
        n = page.evaluate("() => window.__changes.length")
        if n == last:
            return
        last = n
        time.sleep(quiet_s)


def _slider(page, label: str, part: str):
    """The element ``part`` (a CSS selector) of the slider labelled ``label``."""
    slider_id = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f'[id="{slider_id}"] {part}').first


def _slider_thumb(page, label: str):
    return _slider(page, label, '[role="slider"]')


def _click_slider(page, label: str, value: float, low: float, high: float) -> None:
    """Click the track of the slider ``label`` where it reads ``value`` (of ``low`` to ``high``)."""
    box = _slider(page, label, ".mantine-Slider-track").bounding_box()
    page.mouse.click(box["x"] + (value - low) / (high - low) * box["width"], box["y"] + box["height"] / 2)


def _play(page, view, fps: int, frames: int) -> dict:
    """Play at ``fps`` until ``frames`` have been shown; frames per second seen in the page."""
    playback = view.playback
    playback.fps.value = fps
    shown, dropped = playback.shown, playback.dropped
    start = page.evaluate("() => performance.now()")
    page.get_by_label("Play").click()
    deadline = time.monotonic() + frames / fps * 4 + 30
    while playback.shown - shown < frames and time.monotonic() < deadline:
        time.sleep(0.05)
    page.get_by_label("Play").click()
    end = page.evaluate("() => performance.now()")
    pictures = [t for name, t in page.evaluate("() => window.__changes") if name == "cameras" and start < t <= end]
    seconds = (end - start) / 1000
    return {
        "fps_asked": fps,
        "frames_shown": playback.shown - shown,
        "dropped": playback.dropped - dropped,
        "shown_per_s_page": len(pictures) / seconds if seconds > 0 else float("nan"),
        # The frames the server drew and sent a second: where it exceeds the page's, the page is the bound.
        "sent_per_s_server": (playback.shown - shown) / seconds if seconds > 0 else float("nan"),
        "seconds": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="sample_logs/test-000000")
    ap.add_argument("--checkpoints", default=str(SHIPPED))
    ap.add_argument("--rounds", type=int, default=8, help="presses of each kind")
    ap.add_argument("--long-log", default=None, help="a 200-frame log to play twice (RSS)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    logs = [a.log] + ([a.long_log] if a.long_log else [])
    rows, playback, memory = {}, [], {}
    with inspector_tab(logs, a.checkpoints) as (_, page, view):
        if view.shared.inspection is None or "feat,loc" not in view.shared.inspection.variants:
            sys.exit(f"browser_latency: error: {a.checkpoints}: expected the feat,loc and feat,loc,query decoders")
        page.evaluate(PROBE)
        page.get_by_text("next ▶").wait_for(timeout=60_000)
        _settle(page, 1.0)
        times: dict[str, list[float]] = {k: [] for k in BUDGETS_MS}
        thumb = _slider_thumb(page, "Decoder layer")
        for _ in range(a.rounds):
            if view.state.frame >= len(view.log) - 1:
                break
            times["frame step"].append(_press(page, lambda: page.get_by_text("next ▶").click()))
            _settle(page)
            times["prior toggle"].append(_press(page, lambda: page.get_by_label("Query priors").click()))
            _settle(page)
            slider = view.model_panel.layer_slider
            low, high = slider.min, slider.max
            to = slider.value - 1 if slider.value > low else slider.value + 1
            click = functools.partial(_click_slider, page, "Decoder layer", to, low, high)
            times["layer change"].append(_press(page, click))
            _settle(page)
            thumb.focus()
            key = "ArrowRight" if slider.value < high else "ArrowLeft"
            times["layer change, keys"].append(_press(page, lambda k=key: thumb.press(k)))
            _settle(page)
            score = view.model_panel.score_slider
            to = (
                round(score.value + score.step, 2)
                if score.value + score.step <= score.max
                else score.value - score.step
            )
            click = functools.partial(_click_slider, page, "Score threshold", to, score.min, score.max)
            times["score threshold"].append(_press(page, click))
            _settle(page)
        for _ in range(max(1, a.rounds // 2)):
            if view.state.frame >= len(view.log) - 1:
                break
            _press(page, lambda: page.get_by_text("next ▶").click())  # a new frame: nothing drawn for it
            _settle(page)
            time.sleep(IDLE_S)
            times["prior toggle, idle"].append(_press(page, lambda: page.get_by_label("Query priors").click()))
            _settle(page)
        page.get_by_role("tab", name="What-ifs").click()
        for _ in range(a.rounds):
            times["what-if edit"].append(_press(page, lambda: page.get_by_label("Blank the depth map").click()))
            _settle(page)
        page.get_by_role("tab", name="View").click()
        for name, t in times.items():
            ok = np.array([x for x in t if x is not None])
            server_ms = view.timings.get(SERVER_TIMING[name], [])
            rows[name] = {
                "server_p50_ms": float(np.percentile(server_ms, 50)) if server_ms else float("nan"),
                "p50_ms": float(np.percentile(ok, 50)) if len(ok) else float("nan"),
                "p95_ms": float(np.percentile(ok, 95)) if len(ok) else float("nan"),
                "presses": len(t),
                "no_change": sum(x is None for x in t),
                "budget_ms": BUDGETS_MS[name],
            }
        for fps in (2, 10):
            playback.append(_play(page, view, fps, 30))
        if a.long_log:
            view.playback.log_dropdown.value = view.shared.names[1]  # as choosing it in the dropdown
            _settle(page)
            n = len(view.log)
            for _ in range(2):
                _play(page, view, 10, n)
            memory = {"frames": n, "rss_mb_after_two_plays": rss_mb()}
    print(f"inspector latency in Chromium, click to the 3D view and both view images changed, {a.log}")
    print(f"{'change':<18} {'p50 ms':>8} {'p95 ms':>8} {'budget':>8} {'presses':>8} {'server p50':>11}")
    for name, r in rows.items():
        budget = f"{r['budget_ms']:.0f}" if r["budget_ms"] else "-"
        server = f"{r['server_p50_ms']:>11.1f}"
        print(f"{name:<18} {r['p50_ms']:>8.1f} {r['p95_ms']:>8.1f} {budget:>8} {r['presses']:>8} {server}")
    print(f"{'play':<18} {'asked':>8} {'shown/s':>8} {'dropped':>8} {'frames':>8} {'server sent/s':>14}")
    for r in playback:
        print(
            f"{'':<18} {r['fps_asked']:>8} {r['shown_per_s_page']:>8.2f} {r['dropped']:>8} {r['frames_shown']:>8} "
            f"{r['sent_per_s_server']:>14.2f}"
        )
    if memory:
        rss = memory["rss_mb_after_two_plays"]
        print(f"server RSS after playing a {memory['frames']}-frame log twice: {rss:.0f} MB")
    if a.json:
        Path(a.json).write_text(json.dumps({"latency": rows, "playback": playback, "memory": memory}, indent=1) + "\n")


if __name__ == "__main__":
    main()
