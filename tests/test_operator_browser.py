"""The operator page in a real browser: Debian's chromium, headless, driven by Playwright (which
downloads no browser here: it is given /usr/bin/chromium). The page loads without console errors,
its trace follows the analysis, a trigger shows within a second of its MAVLink STATUSTEXT with
its marked thumbnail and then its clip link, the resend action re-sends captures, and text from
outside is shown as text. Screenshots go to ``$DINO_TEST_ARTEFACTS`` (default out/test-artefacts)."""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import pytest

from dino_explorer.companion.daemon import Daemon
from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.operator.feed import OperatorFeed
from dino_explorer.companion.operator.routes import OperatorRoutes
from dino_explorer.companion.uplink.http import ClipServer
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames, wait_until
from tests.test_daemon_mavlink import Peer, free_udp_port

pytestmark = [pytest.mark.slow, pytest.mark.integration]

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
TOKEN = "pilot-browser_0123456789"
ARTEFACTS = Path(os.environ.get("DINO_TEST_ARTEFACTS", Path(__file__).resolve().parents[1] / "out" / "test-artefacts"))


@pytest.fixture
def browser():
    if not os.path.exists(CHROMIUM):
        pytest.skip("no chromium (Debian's package: apt-get install chromium; scripts/setup.sh installs it)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (the dev extra) is not installed")
    profile = tempfile.mkdtemp(prefix="dino-chromium-")
    with sync_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=FLAGS, viewport={"width": 1200, "height": 800}
        )
        try:
            yield ctx
        finally:
            ctx.close()
            shutil.rmtree(profile, ignore_errors=True)


COCKPIT_JS = """new Promise((resolve) => {
  const machinize = (s) => s.toLowerCase().trim().replace(/[^a-zA-Z0-9-]/g, '-').replace(/-+/g, '-')
    .replace(/^-+|-+$/g, '');
  const guessed = (s) => { const v = s.toString().toLowerCase();
    if (v === 'true' || v === 'false') return 'boolean';
    if (!isNaN(Number(v)) && v !== '') return 'number'; return 'string'; };
  const types = {}, values = {}, invalid = [];
  const ws = new WebSocket(%r);
  ws.onmessage = (event) => {
    const trimmed = event.data.trim(); const eq = trimmed.indexOf('=');
    if (eq === -1) { invalid.push(trimmed); return; }
    const name = trimmed.substring(0, eq).trim(); let value = trimmed.substring(eq + 1);
    const quoted = (value.startsWith('"') && value.endsWith('"')) || (value.startsWith("'") && value.endsWith("'"));
    if (quoted) value = value.slice(1, -1);
    const id = 'external/' + machinize(name);
    if (!(id in types)) types[id] = quoted ? 'string' : guessed(value);
    values[id] = types[id] === 'number' ? Number(value)
      : types[id] === 'boolean' ? value.toLowerCase() === 'true' : value;
    if (Object.keys(types).length >= 4) { ws.close(); resolve({types, values, invalid}); }
  };
  ws.onerror = () => resolve({error: 'websocket error', types, values, invalid});
  setTimeout(() => resolve({error: 'timeout', types, values, invalid}), 8000);
})"""


def until(page, expr: str, timeout_s: float) -> None:
    """Poll a JavaScript expression from here (Playwright's wait_for_function evaluates its predicate
    with eval inside the page, which the page's Content-Security-Policy forbids, as it should)."""
    assert wait_until(lambda: page.evaluate(expr), timeout_s), f"not within {timeout_s} s: {expr}"


def watch(page) -> list[str]:
    problems: list[str] = []
    page.on(
        "console", lambda m: problems.append(f"console.{m.type}: {m.text}") if m.type in ("error", "warning") else None
    )
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
    return problems


def test_live_page_follows_the_daemon(tmp_path: Path, browser) -> None:
    port = free_udp_port()
    video = make_video(tmp_path / "dive.mp4", seconds=30.0, fps=10, change_every_s=3.0)
    cfg = daemon_config(
        tmp_path,
        video,
        mavlink={"enabled": True, "connection": f"udpin:127.0.0.1:{port}", "wait_vehicle_s": 5.0, "heartbeat_hz": 4.0},
        clips={"http_token": TOKEN},
        # the default detector (excess, region score: the triggers say where), with
        # daemon_config's short refractory: several triggers in 12 s
        surprise={"excess": {"refractory_sec": 1.0}},
    )
    frames = video_frames(video)
    peer = Peer(port)
    arrived: dict[int, float] = {}  # id(message) -> wall-clock time the peer took it

    class Stamped(list):
        def append(self, m) -> None:
            arrived[id(m)] = time.time()
            super().append(m)

    peer.msgs = Stamped()
    peer.thread.start()
    daemon = Daemon(cfg, ListSource(frames, fps=10, realtime=True))
    daemon.services.camera.clock = daemon.clock
    stop = threading.Event()
    th = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
    th.start()
    try:
        assert peer.wait(lambda: daemon.services.vehicle.link.link_up), "vehicle never seen"
        page = browser.new_page()
        problems = watch(page)
        base = f"http://127.0.0.1:{daemon.services.server.port}/"
        page.goto(base + f"?token={TOKEN}")
        page.wait_for_selector("#conn.good", timeout=10_000)
        daemon.services.camera.release.set()

        # the trace follows the analysis steps
        until(page, "Number(document.getElementById('trace').dataset.last) >= 5", 20.0)
        first = int(page.get_attribute("#trace", "data-last"))
        until(page, f"Number(document.getElementById('trace').dataset.last) > {first + 3}", 10.0)
        assert int(page.get_attribute("#trace", "data-points")) > first

        # the browser's own WebSocket (what Cockpit, a web page, uses), read with Cockpit's parsing
        # (src/libs/generic-websocket.ts parseAndInjectMessage, src/libs/utils.ts machinizeString,
        # src/libs/utils-data-lake.ts guessedTypeFromString), from this page (its CSP allows 'self')
        lake = page.evaluate(COCKPIT_JS % (f"ws://127.0.0.1:{daemon.services.server.port}/ws?token={TOKEN}",))
        assert lake["types"] == {
            "external/dino-surprise": "number",
            "external/dino-threshold": "number",
            "external/dino-triggers": "number",
            "external/dino-link": "string",
        }, lake
        assert lake["values"]["external/dino-link"] == "up" and lake["values"]["external/dino-surprise"] >= 0

        # each of the first two triggers is on the page within 1 s of its STATUSTEXT at the GCS: the
        # page stamps when it first showed a trigger (Date.now()), the peer when the message came
        latencies = []
        for seq in (0, 1):
            got = peer.wait(
                lambda s=seq: [m for m in peer.of("STATUSTEXT") if m.text.startswith(f"DINO trigger #{s} ")],
                timeout=30.0,
            )
            assert got, f"no STATUSTEXT for trigger #{seq}"
            li = page.wait_for_selector(f'#triggers li[data-seq="{seq}"]', state="attached", timeout=10_000)
            latencies.append(int(li.get_attribute("data-shown-ms")) / 1000 - arrived[id(got[0])])
        assert max(latencies) < 1.0, f"page - STATUSTEXT: {latencies} s (load {os.getloadavg()[0]:.1f})"
        li = page.locator('#triggers li[data-seq="0"]')
        until(
            page,
            "(() => { const i = document.querySelector('#triggers li[data-seq=\"0\"] img');"
            " return !!i && i.complete && i.naturalWidth > 0; })()",
            5.0,
        )
        assert "row " in li.inner_text() and "col " in li.inner_text()  # where in the image
        link = page.wait_for_selector('#triggers li[data-seq="0"] a', timeout=20_000)  # once the clip is written
        href = link.get_attribute("href")
        assert href.startswith("event_000000.mp4?token=")
        clip = page.request.get(base + href)
        assert clip.status == 200 and clip.headers["content-type"] == "video/mp4"

        # the action: POST resends the last captures to the GCS
        before = len(peer.of("CAMERA_IMAGE_CAPTURED"))
        resp = page.request.post(base + f"api/resend_captures?last=2&token={TOKEN}")
        assert resp.status == 202
        queued = resp.json()["queued"]
        assert peer.wait(lambda: len(peer.of("CAMERA_IMAGE_CAPTURED")) >= before + len(queued), 5.0)
        again = [m.image_index for m in peer.of("CAMERA_IMAGE_CAPTURED")[before:]]
        assert again[: len(queued)] == queued

        ARTEFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTEFACTS / "operator_page_live.png"), full_page=True)
        assert not problems, problems
        print(
            f"load {os.getloadavg()[0]:.1f}: trigger latency page - STATUSTEXT: {[round(x, 3) for x in latencies]} s; "
            f"screenshot {ARTEFACTS / 'operator_page_live.png'}"
        )
    finally:
        stop.set()
        th.join(30)
        peer.stop.set()
        peer.thread.join(5)
        peer.conn.close()


def test_text_from_outside_stays_text(tmp_path: Path, browser) -> None:
    evil = '<img src=x onerror="window.pwned=1">'
    events = EventLog(tmp_path / "events.jsonl")
    feed = OperatorFeed(events, tmp_path / "clips", {"encoder": evil})
    feed.status(link=evil, camera="ok")
    srv = ClipServer(tmp_path / "clips", "127.0.0.1", 0, routes=OperatorRoutes(feed, 8).routes())
    srv.start()
    try:
        page = browser.new_page()
        problems = watch(page)
        page.goto(f"http://127.0.0.1:{srv.port}/")
        page.wait_for_selector("#conn.good", timeout=10_000)
        chips = page.inner_text("#status")
        assert f"link: {evil}" in chips and f"encoder: {evil}" in chips
        assert page.locator("#status img").count() == 0
        assert page.evaluate("window.pwned") is None
        ARTEFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTEFACTS / "operator_page_escaped.png"))
        assert not problems, problems
    finally:
        feed.close()
        srv.stop()
        events.close()
