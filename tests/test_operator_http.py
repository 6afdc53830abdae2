"""The operator page's routes on the clip server (dino_explorer/companion/operator/routes.py) with real clients on
127.0.0.1: what BlueOS and Cockpit read (checked against their sources' schemas), the feed, the
thumbnails, the token, and hostile requests (long URLs, bad queries, wrong methods, many connections)."""

from __future__ import annotations

import http.client
import json
import socket
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.operator import blueos
from dino_explorer.companion.operator.feed import RECENT, THUMBS, OperatorFeed
from dino_explorer.companion.operator.routes import OperatorRoutes
from dino_explorer.companion.operator.thumbs import FrameRing, marked_jpeg
from dino_explorer.companion.surprise.where import Where
from dino_explorer.companion.uplink.http import ClipServer

TOKEN = "pilot-token_0123456789"
WHERE = Where(3, 4, "fast", (6, 1), (9.0, 2.0), ((0.5, 1 / 3, 0.75, 2 / 3), (0.25, 0.0, 0.5, 1 / 3)))


def rec(seq: int, **kw) -> EventRecord:
    base = dict(
        seq=seq,
        t_s=1.0 + seq,
        time_boot_ms=1000 * (1 + seq),
        time_utc_us=1_700_000_000_000_000,
        score=0.5,
        raw=0.6,
        threshold=0.25,
        sample_index=5 + seq,
        confirmed_t_s=1.2 + seq,
    )
    base.update(kw)
    return EventRecord(**base)


def get(srv: ClipServer, path: str, method: str = "GET", headers: dict | None = None):
    c = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
    try:
        c.request(method, path, headers=headers or {})
        r = c.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        c.close()


@pytest.fixture
def served(tmp_path: Path):
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "event_000001.mp4").write_bytes(b"\x00" * 100)
    with EventLog(tmp_path / "events.jsonl") as log:  # an earlier run's triggers
        log.append(rec(0, clip=str(clips / "event_000000.mp4")))
        log.append(rec(1, clip=str(clips / "event_000001.mp4"), where=WHERE))
    events = EventLog(tmp_path / "events.jsonl")
    feed = OperatorFeed(events, clips, {"encoder": "lite", "motion": "dis", "score": "region"})
    srv = ClipServer(
        clips, "127.0.0.1", 0, token=TOKEN, timeout_s=1.0, max_connections=4, routes=OperatorRoutes(feed, 4).routes()
    )
    srv.start()
    yield srv, feed, events
    feed.close()
    srv.stop()
    events.close()


def test_blueos_register_service_matches_its_helper(served) -> None:
    """core/services/helper/main.py ServiceMetadata: name, description, icon, company, version,
    webpage, api (str); works_in_relative_paths (bool), extras (str -> str). No token needed."""
    srv, _, _ = served
    status, headers, body = get(srv, "/register_service")
    assert status == 200 and headers["Content-Type"] == "application/json"
    meta = json.loads(body)
    for key in ("name", "description", "icon", "company", "version", "webpage", "api"):
        assert isinstance(meta[key], str), key
    assert meta["works_in_relative_paths"] is True
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in meta["extras"].items())
    assert blueos.sanitized(meta["name"]) == "dinoexplorer"  # re.sub(r"[^a-z0-9]", "", name.lower())
    assert TOKEN not in body.decode()


def test_cockpit_extras_match_its_schema(served) -> None:
    """src/libs/blueos/schemas.ts ExtrasJsonSchema (camelCase, parsed as is): targetCockpitApiVersion
    and targetSystem strings; widgets need name, iframeUrl and iconUrl or iframeIcon; an http-request
    action's config needs name, url, method (GET/POST/...), headers, urlParams (str -> str), body."""
    srv, _, _ = served
    meta = json.loads(get(srv, "/register_service")[2])
    status, _, body = get(srv, meta["extras"]["cockpit"])
    assert status == 200
    ex = json.loads(body)
    assert isinstance(ex["targetCockpitApiVersion"], str) and isinstance(ex["targetSystem"], str)
    (w,) = ex["widgets"]
    assert isinstance(w["name"], str) and isinstance(w["iframeUrl"], str)
    assert "iconUrl" in w or "iframeIcon" in w
    assert w["useExtensionPathAsBaseUrl"] is True and w["iframeUrl"] == "/"
    assert get(srv, w["iframeIcon"])[0] == 200  # the icon is served (relative to the extension's path)
    (a,) = ex["actions"]
    assert a["type"] == "http-request" and isinstance(a["id"], str) and isinstance(a["name"], str)
    cfg = a["config"]
    assert cfg["method"] in ("GET", "POST", "PUT", "DELETE", "PATCH")
    assert all(isinstance(cfg[k], str) for k in ("name", "url", "body"))
    assert all(isinstance(v, str) for d in (cfg["headers"], cfg["urlParams"]) for v in d.values())
    assert cfg["url"] == "http://{{ vehicle-address }}/extensionv2/dinoexplorer/api/resend_captures"
    assert TOKEN not in body.decode()


def test_page_and_assets_are_served_whole_and_self_contained(served) -> None:
    srv, _, _ = served
    status, headers, page = get(srv, f"/?token={TOKEN}")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert "script-src 'self'" in headers["Content-Security-Policy"]
    assert headers["X-Content-Type-Options"] == "nosniff"
    html = page.decode()
    for ref in ("static/app.js", "static/app.css", "static/icon.svg"):
        assert ref in html
        assert get(srv, "/" + ref)[0] == 200  # public: they hold no data
    everything = html + b"".join(get(srv, "/static/" + n)[2] for n in ("app.js", "app.css")).decode()
    assert "http://" not in everything.replace("http://www.w3.org/2000/svg", "")  # no CDN, no font
    assert "https://" not in everything and "innerHTML" not in everything


def test_token_guards_page_feed_thumb_socket_and_action(served) -> None:
    srv, _, _ = served
    for path, method in (
        ("/", "GET"),
        ("/api/feed", "GET"),
        ("/api/thumb?seq=1", "GET"),
        ("/ws", "GET"),
        ("/api/resend_captures", "POST"),
        ("/event_000001.mp4", "GET"),
    ):
        assert get(srv, path, method)[0] == 401, path
        assert get(srv, path + ("&" if "?" in path else "?") + "token=wrong-token-0000000", method)[0] == 401
    assert get(srv, "/api/feed", headers={"Authorization": f"Bearer {TOKEN}"})[0] == 200
    assert get(srv, f"/api/feed?since=0&token={TOKEN}")[0] == 200


def test_feed_carries_trace_triggers_and_status(served) -> None:
    srv, feed, _ = served
    for i in range(5):
        feed.step(i, 0.2 * i, float(i), 0.5 * i, float("nan") if i < 2 else 1.0)
    feed.status(link="connected", fps=9.5, camera="ok", analysed=5, skipped=0, bsr=float("inf"))
    d = json.loads(get(srv, f"/api/feed?since=2&token={TOKEN}")[2])
    assert d["step"] == 4
    assert d["trace"] == [[3, pytest.approx(0.6), 3.0, 1.5, 1.0], [4, 0.8, 4.0, 2.0, 1.0]]
    assert json.loads(get(srv, f"/api/feed?since=-1&token={TOKEN}")[2])["trace"][0] == [0, 0.0, 0.0, 0.0, None]
    assert d["status"]["bsr"] is None and d["status"]["link"] == "connected"  # inf is not JSON
    assert [t["seq"] for t in d["triggers"]] == [1, 0] and d["count"] == 2  # from the log, newest first
    assert d["triggers"][0]["where"] == WHERE.to_dict()
    assert d["triggers"][0]["clip"] == "event_000001.mp4" and d["triggers"][0]["clip_ready"] is True
    assert d["triggers"][1]["clip_ready"] is False and d["triggers"][1]["where"] is None


def test_trigger_thumbnail_is_the_frame_with_its_regions_marked(served) -> None:
    srv, feed, _ = served
    ring = FrameRing(size=4)
    frame = np.full((360, 640, 3), 40, np.uint8)
    for t in (0.0, 0.2, 0.4, 0.6, 0.8):
        ring.add(t, frame)
    assert ring.get(0.0) is None and ring.get(0.8).shape == (180, 320, 3)  # bounded, downscaled
    feed.trigger(rec(2, t_s=0.8, where=WHERE), marked_jpeg(ring.get(0.8), WHERE))
    status, headers, body = get(srv, f"/api/thumb?seq=2&token={TOKEN}")
    assert status == 200 and headers["Content-Type"] == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)  # BGR
    assert img is not None and img.shape == (180, 320, 3)
    # the strongest region (row 1, col 2: x 160-240, y 60-120) has its red border, nothing inside
    border, inside, outside = img[60, 170:230], img[85:95, 190:210], img[150:170, 20:60]
    assert (border[:, 2] > 180).all() and (border[:, 0] < 120).all()
    assert np.abs(inside.astype(int) - 40).max() < 12 and np.abs(outside.astype(int) - 40).max() < 12
    assert get(srv, f"/api/thumb?seq=0&token={TOKEN}")[0] == 404  # an earlier run's: no frame kept
    d = json.loads(get(srv, f"/api/feed?token={TOKEN}")[2])
    assert d["triggers"][0]["seq"] == 2 and d["triggers"][0]["thumb"] is True and d["count"] == 3
    for i in range(3, 3 + max(RECENT, THUMBS) + 5):
        feed.trigger(rec(i), b"jpeg")
    assert feed.thumbnail(2) is None and len(json.loads(get(srv, f"/api/feed?token={TOKEN}")[2])["triggers"]) == RECENT


def test_resend_action_is_post_only_bounded_and_queued_once(served) -> None:
    srv, feed, _ = served
    assert get(srv, f"/api/resend_captures?token={TOKEN}")[0] == 405  # GET is not an action
    status, _, body = get(srv, f"/api/resend_captures?last=5&token={TOKEN}", "POST")
    assert status == 202 and json.loads(body) == {"queued": [0, 1]}  # only two triggers exist
    assert get(srv, f"/api/resend_captures?token={TOKEN}", "POST")[0] == 429  # the first still waits
    assert feed.take_resend() == [0, 1] and feed.take_resend() == []
    for i in range(2, 40):
        feed.trigger(rec(i), None)
    status, _, body = get(srv, f"/api/resend_captures?last=999&token={TOKEN}", "POST")
    assert json.loads(body)["queued"] == list(range(20, 40))  # at most RESEND_MAX


@pytest.mark.parametrize(
    "path, want",
    [
        ("/api/feed?since=abc", 400),
        ("/api/feed?since=1&since=2", 400),
        ("/api/feed?since=99999999999999999999", 400),
        ("/api/feed?since=%ff", 400),
        ("/api/feed?a=1&b=2&c=3&d=4&e=5&since=1", 400),
        ("/api/thumb", 400),
        ("/api/thumb?seq=-3", 404),
        ("/api/thumb?seq=1e3", 400),
        ("/api/feed/../../etc/passwd", 404),
        ("/static/../routes.py", 404),
        ("/static/index.html", 404),  # the page is / (behind the token), not a public asset
        ("/static/app.js%00", 400),
    ],
)
def test_hostile_queries_and_paths_are_refused(served, path: str, want: int) -> None:
    srv, _, _ = served
    sep = "&" if "?" in path else "?"
    status, _, body = get(srv, f"{path}{sep}token={TOKEN}")
    assert status == want, body
    assert b"Traceback" not in body


def test_wrong_methods_long_urls_and_many_connections(served) -> None:
    srv, _, _ = served
    assert get(srv, f"/event_000001.mp4?token={TOKEN}", "POST")[0] == 501  # clips: GET/HEAD only, as before
    assert get(srv, f"/api/feed?token={TOKEN}", "POST")[0] == 405
    assert get(srv, f"/api/feed?token={TOKEN}", "DELETE")[0] == 501  # http.server: no such method
    assert get(srv, "/api/feed?since=1&token=" + TOKEN + "&x=" + "a" * 70_000)[0] == 414
    # more idle connections than the cap: the rest are told 503 at once, and the server recovers
    idle = [socket.create_connection(("127.0.0.1", srv.port), timeout=5) for _ in range(4)]
    try:
        extra = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        assert extra.recv(100).startswith(b"HTTP/1.0 503")
        extra.close()
    finally:
        for s in idle:
            s.close()
    results: list[int] = []
    lock = threading.Lock()

    def one() -> None:
        try:
            code = get(srv, f"/api/feed?token={TOKEN}")[0]
        except OSError:
            code = -1
        with lock:
            results.append(code)

    threads = [threading.Thread(target=one) for _ in range(40)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert set(results) <= {200, 503, -1} and 200 in results
    assert get(srv, f"/api/feed?token={TOKEN}")[0] == 200
