"""An announced clip that is still being recorded is answered 503 + Retry-After, never 404
(dino_explorer/companion/uplink/http.py), and the ground's fetcher waits what the server asks
(dino_explorer/ground/clip_fetch.py). A client that takes the announcement's URL at its word
must not conclude the clip is lost."""

from __future__ import annotations

import email.message
import http.client
import logging
import urllib.error
from pathlib import Path

import numpy as np
import pytest

from dino_explorer.companion.uplink import http as clip_http
from dino_explorer.companion.uplink.clips import ClipWriter
from dino_explorer.companion.uplink.h264 import H264Encoder
from dino_explorer.companion.uplink.http import ClipServer
from dino_explorer.companion.uplink.ring import FrameRing
from dino_explorer.ground.clip_fetch import RETRY_MAX_S, RETRY_MIN_S, ClipFetcher, retry_after_s
from tests.waiting import wait_until

FPS = 10.0


def _enc() -> H264Encoder:
    return H264Encoder(64, 48, FPS, 300_000)


def _ask(port: int, name: str, method: str = "GET") -> tuple[int, dict[str, str], bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request(method, "/" + name)
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        conn.close()


def _pending_clip(clips: Path) -> tuple[ClipWriter, Path, FrameRing]:
    """A real writer with one clip scheduled (announced) whose window has not passed yet."""
    w = ClipWriter(clips, 64, 48, FPS, window_s=0.5, max_count=10, max_bytes=10**9, make_encoder=_enc)
    ring = FrameRing(capacity_s=10.0, max_bytes=10**9)
    rng = np.random.default_rng(5)
    for i in range(30):
        ring.add(i, i / FPS, rng.integers(0, 255, (48, 64, 3), np.uint8))
    path = w.schedule(0, 2.0, ring, last_index=21)  # window [1.5, 2.5]; confirmed at 2.1 s
    assert path is not None and not path.exists()
    return w, path, ring


@pytest.fixture
def server(tmp_path: Path):
    srv = ClipServer(tmp_path / "clips", "127.0.0.1", 0)
    srv.start()
    yield srv
    srv.stop()


def test_a_pending_clip_is_503_with_retry_after_then_200_and_a_missing_one_404(server, caplog) -> None:
    w, path, _ring = _pending_clip(server.dir)
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.uplink.http"):
        for method in ("GET", "HEAD"):
            status, headers, body = _ask(server.port, path.name, method)
            assert (status, headers["retry-after"], body) == (503, "1", b"")
    assert server.counts["pending"] == 2 and not caplog.records  # normal traffic: counted, not logged
    assert _ask(server.port, "event_000001.mp4")[0] == 404  # never announced
    w.work(100)
    assert w.poll(2.9, _enc().extradata) == [path]  # the window passed: the clip is written
    status, _headers, body = _ask(server.port, path.name)
    assert status == 200 and body == path.read_bytes() and len(body) > 0


def test_a_clip_renamed_in_between_the_two_looks_is_served_not_404(server, monkeypatch) -> None:
    clip = server.dir / "event_000009.mp4"
    clip.write_bytes(b"\x00" * 64)
    real = clip_http._open_clip
    calls = []

    def first_misses(path: Path) -> int:
        # the first open misses it, as when the writer's rename lands just after it; by the time
        # the segment directory is looked for, it has been removed (rename first, then removal)
        calls.append(path)
        if len(calls) == 1:
            raise FileNotFoundError(path)
        return real(path)

    monkeypatch.setattr(clip_http, "_open_clip", first_misses)
    status, _headers, body = _ask(server.port, clip.name)
    assert (status, body, len(calls)) == (200, b"\x00" * 64, 2)


def _http_error(code: int, retry_after: str | None) -> urllib.error.HTTPError:
    headers = email.message.Message()
    if retry_after is not None:
        headers["Retry-After"] = retry_after
    return urllib.error.HTTPError("http://x/e.mp4", code, "x", headers, None)


@pytest.mark.parametrize(
    ("code", "value", "want"),
    [
        (503, "3", 3.0),
        (503, "0.5", 0.5),
        (503, "0", RETRY_MIN_S),
        (503, "-7", RETRY_MIN_S),
        (503, "1e9", RETRY_MAX_S),
        (503, "nan", 1.0),
        (503, "inf", 1.0),
        (503, "Wed, 21 Oct 2026 07:28:00 GMT", 1.0),  # the date form: the fetcher's own pace
        (503, "9" * 5000, 1.0),
        (503, None, 1.0),
        (404, "3", 1.0),  # only a 503 asks to wait
    ],
)
def test_retry_after_is_read_and_clamped(code: int, value: str | None, want: float) -> None:
    assert retry_after_s(_http_error(code, value), 1.0) == want


def test_retry_after_of_other_errors_is_the_default() -> None:
    assert retry_after_s(ConnectionRefusedError(), 0.25) == 0.25


def test_the_ground_fetcher_waits_for_a_pending_clip_and_downloads_it(server, tmp_path: Path) -> None:
    w, path, _ring = _pending_clip(server.dir)
    fetcher = ClipFetcher(tmp_path / "ground", max_tries=50, retry_s=5.0)  # Retry-After (1 s) sets the pace
    fetcher.start()
    try:
        fetcher.submit(0, server.url_for(path.name))
        wait_until(lambda: server.counts["pending"] >= 1, 10.0, "the fetcher told the clip is pending")
        w.work(100)
        assert w.poll(2.9, _enc().extradata) == [path]
        wait_until(fetcher.idle, 10.0, "the fetcher done")
    finally:
        fetcher.stop()
    (res,) = fetcher.results
    assert res.path is not None and res.path.read_bytes() == path.read_bytes() and res.tries >= 2
