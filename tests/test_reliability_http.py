"""The clip HTTP server against a hostile network, with real clients on 127.0.0.1: symlinks,
malformed paths, Range/resume (http.client, urllib, curl), timeouts, the connection cap, the token."""

from __future__ import annotations

import http.client
import logging
import os
import shutil
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.uplink.http import ClipServer, parse_range, read_token
from tests.waiting import wait_until

TOKEN = "s3cret-token_0123456789"


@pytest.mark.parametrize(
    "header, size, want",
    [
        ("bytes=0-99", 1000, (0, 99)),
        ("bytes=100-", 1000, (100, 999)),
        ("bytes=-100", 1000, (900, 999)),
        ("bytes=-5000", 1000, (0, 999)),  # a suffix longer than the file: all of it
        ("bytes=990-5000", 1000, (990, 999)),  # the end clamps to the last byte
        ("bytes=999-999", 1000, (999, 999)),
        ("bytes=1000-", 1000, "unsatisfiable"),
        ("bytes=-0", 1000, "unsatisfiable"),
        ("bytes=0-", 0, "unsatisfiable"),
        ("bytes=5-1", 1000, None),  # invalid: ignored, the whole file
        ("bytes=0-1,5-9", 1000, None),  # several ranges: the whole file
        ("items=0-1", 1000, None),
        ("bytes=-", 1000, "unsatisfiable"),  # a bytes= value that does not parse: 416
        ("bytes=abc-", 1000, "unsatisfiable"),
        ("bytes=" + "9" * 5000 + "-", 1000, "unsatisfiable"),  # the probe's 5,000 digits: past any end
        ("bytes=0-" + "9" * 5000, 1000, (0, 999)),  # a last byte that large: to the end
        ("bytes=-" + "9" * 5000, 1000, (0, 999)),  # a suffix that large: all of it
        ("bytes=" + "0" * 40 + "7-" + "0" * 30 + "9", 1000, (7, 9)),  # leading zeros are not size
        (None, 1000, None),
    ],
)
def test_parse_range_hand_computed(header, size, want) -> None:
    assert parse_range(header, size) == want


@pytest.fixture
def served(tmp_path: Path):
    clips = tmp_path / "clips"
    clips.mkdir()
    data = os.urandom(300_000)
    (clips / "event_000000.mp4").write_bytes(data)
    (clips / "event_000001.mp4.part").write_bytes(b"half")
    (tmp_path / "secret.mp4").write_bytes(b"outside")
    os.symlink(tmp_path / "secret.mp4", clips / "event_000002.mp4")
    os.symlink("/etc/passwd", clips / "passwd.mp4")
    os.symlink(clips / "event_000000.mp4", clips / "event_000003.mp4")  # even inside: refused
    srv = ClipServer(clips, "127.0.0.1", 0, timeout_s=0.5, max_connections=3)
    srv.start()
    yield srv, data
    srv.stop()


def get(srv: ClipServer, path: str, headers: dict | None = None, method: str = "GET"):
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
    try:
        conn.request(method, path, headers=headers or {})
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        conn.close()


def raw(srv: ClipServer, data: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
        return out


def test_ranges_and_resume(served) -> None:
    srv, data = served
    st, h, body = get(srv, "/event_000000.mp4")
    assert (st, body, h["Accept-Ranges"], h["Content-Type"]) == (200, data, "bytes", "video/mp4")
    st, h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=100-199"})
    assert (st, body, h["Content-Range"], h["Content-Length"]) == (206, data[100:200], "bytes 100-199/300000", "100")
    st, h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=-10"})
    assert (st, body, h["Content-Range"]) == (206, data[-10:], "bytes 299990-299999/300000")
    st, h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=300000-"})
    assert (st, body, h["Content-Range"]) == (416, b"", "bytes */300000")
    st, _h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=0-1,5-9"})
    assert (st, body) == (200, data)
    etag = h_etag = get(srv, "/event_000000.mp4", method="HEAD")[1]["ETag"]
    st, _h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=10-", "If-Range": '"stale"'})
    assert (st, body) == (200, data)  # the file changed since: the whole of it
    # a flaky tether: the first download dies after 120 kB, the client resumes with If-Range
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
    conn.request("GET", "/event_000000.mp4")
    r = conn.getresponse()
    part = r.read(120_000)
    r.close()  # the tether drops: the rest never arrives
    conn.close()
    st, h, rest = get(srv, "/event_000000.mp4", {"Range": f"bytes={len(part)}-", "If-Range": h_etag})
    assert st == 206 and part + rest == data and etag == h["ETag"]
    req = urllib.request.Request(srv.url_for("event_000000.mp4"), headers={"Range": "bytes=0-0"})
    with urllib.request.urlopen(req, timeout=5) as resp:
        assert resp.status == 206 and resp.read() == data[:1]


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_curl_resumes_a_partial_download(served, tmp_path: Path) -> None:
    srv, data = served
    out = tmp_path / "dl.mp4"
    out.write_bytes(data[:123_456])  # what a cut download left
    proc = subprocess.run(
        ["curl", "-sS", "-f", "-C", "-", "-o", str(out), "-D", "-", srv.url_for("event_000000.mp4")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 0, proc.stderr
    assert "206" in proc.stdout.splitlines()[0] and "Content-Range: bytes 123456-299999/300000" in proc.stdout
    assert out.read_bytes() == data


def test_no_escape_and_malformed_paths(served, capfd: pytest.CaptureFixture, caplog: pytest.LogCaptureFixture) -> None:
    srv, _data = served
    capfd.readouterr()
    with caplog.at_level(logging.WARNING, logger="dino_explorer.companion.uplink.http"):
        for path, code in [
            ("/event_000002.mp4", 403),
            ("/passwd.mp4", 403),
            ("/event_000003.mp4", 403),
            ("/event_000001.mp4.part", 404),
            ("/..%2fsecret.mp4", 404),
            ("/%2e%2e/secret.mp4", 404),
            ("/event_000000.mp4%00", 400),
            ("/%00", 400),
            ("/%ff%fe.mp4", 400),
            ("/", 403),
            ("/.hidden.mp4", 404),
            ("/nothere.mp4", 404),
            ("/etc/passwd", 404),
        ]:
            assert get(srv, path)[0] == code, path
        assert raw(srv, b"GET http://evil/event_000000.mp4 HTTP/1.0\r\n\r\n").startswith(b"HTTP/1.0 400")
        assert b"Error code: 400" in raw(srv, b"\x16\x03\x01garbage\r\n\r\n")  # a TLS hello (HTTP/0.9 form)
        assert raw(srv, b"GET /" + b"a" * 70_000 + b" HTTP/1.0\r\n\r\n").split(b" ")[1] == b"414"
        assert raw(srv, b"POST /event_000000.mp4 HTTP/1.0\r\nContent-Length: 1\r\n\r\nx").split(b" ")[1] == b"501"
        for _ in range(5):  # the same kind again: counted, not logged again
            assert get(srv, "/passwd.mp4")[0] == 403
    err = capfd.readouterr().err
    assert "Traceback" not in err and err == ""
    assert srv.counts["symlink"] == 8 and srv.counts["bad-path"] == 4
    warned = [r.getMessage().split(" (")[0] for r in caplog.records]
    assert len(warned) == len(set(warned)), warned  # one line per kind


@pytest.mark.integration  # real-time: waits out the server's 1.5 s read timeout on loopback
def test_read_timeout_and_connection_cap(tmp_path: Path) -> None:
    clips = tmp_path / "c"
    clips.mkdir()
    (clips / "event_000000.mp4").write_bytes(b"clip")
    srv = ClipServer(clips, "127.0.0.1", 0, timeout_s=1.5, max_connections=3)
    srv.start()
    try:
        before = threading.active_count()
        t0 = time.monotonic()
        idle = [socket.create_connection(("127.0.0.1", srv.port), timeout=5) for _ in range(3)]
        wait_until(lambda: sum(srv.httpd.per_client.values()) == 3, 1.0, "the three idle connections admitted")
        extra = [socket.create_connection(("127.0.0.1", srv.port), timeout=5) for _ in range(20)]
        answers = [s.recv(200) for s in extra]
        assert time.monotonic() - t0 < 1.4, "the refusals must not wait for the idle ones"
        assert all(a.startswith(b"HTTP/1.0 503") for a in answers), answers
        assert threading.active_count() <= before + 3  # no thread for a refused connection
        for s in idle:  # the server closes each idle socket after timeout_s
            assert s.recv(100) == b""
        assert 1.3 < time.monotonic() - t0 < 4.0
        for s in idle + extra:
            s.close()
        assert get(srv, "/event_000000.mp4")[2] == b"clip"  # and serves again
        # 3 x "Request timed out" (the read) or "deadline" (the reaper), whichever came first
        assert srv.counts["busy"] == 20 and srv.counts["request"] + srv.counts["deadline"] == 3
    finally:
        srv.stop()


def test_token(tmp_path: Path) -> None:
    clips = tmp_path / "c"
    clips.mkdir()
    (clips / "event_000000.mp4").write_bytes(b"clip")
    srv = ClipServer(clips, "127.0.0.1", 0, token=TOKEN)
    srv.start()
    try:
        assert srv.url_for("event_000000.mp4").endswith(f"/event_000000.mp4?token={TOKEN}")
        assert get(srv, "/event_000000.mp4")[0] == 401
        assert get(srv, "/event_000000.mp4?token=wrong-token-0123456789")[0] == 401
        assert get(srv, "/event_000000.mp4", {"Authorization": "Bearer nope"})[0] == 401
        assert get(srv, "/event_000000.mp4", {"Authorization": f"Bearer {TOKEN}"})[2] == b"clip"
        with urllib.request.urlopen(srv.url_for("event_000000.mp4"), timeout=5) as r:
            assert r.read() == b"clip"
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(srv.base_url + "event_000000.mp4", timeout=5)
        assert e.value.code == 401 and e.value.headers["WWW-Authenticate"].startswith("Bearer")
    finally:
        srv.stop()
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    assert read_token("", str(f)) == TOKEN and read_token("", "") == ""
    for args, msg in [
        (("x" * 20, str(f)), "both set"),
        (("short", ""), "16-128"),
        (("has space in it 0123", ""), "16-128"),
        (("", str(tmp_path / "none")), "cannot be read"),
    ]:
        with pytest.raises(UserError, match=msg):
            read_token(*args)


def test_a_file_url_longer_than_mavlink_holds_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UserError, match=r"file_url would be \d+ characters, CAMERA_IMAGE_CAPTURED holds 205"):
        ClipServer(tmp_path, "127.0.0.1", 0, url_host="h" * 100, token="t" * 100)
    ClipServer(tmp_path, "127.0.0.1", 0, url_host="h" * 20, token="t" * 100).stop()


def test_huge_range_gets_416_not_silence(served) -> None:
    srv, _data = served
    st, h, body = get(srv, "/event_000000.mp4", {"Range": "bytes=" + "1" * 5000 + "-"})
    assert (st, h["Content-Range"], body) == (416, "bytes */300000", b"")
    assert get(srv, "/event_000000.mp4")[0] == 200  # and the server is fine


def test_an_http_0_9_request_gets_an_error_not_the_clip(served) -> None:
    """A two-word request line is HTTP/0.9, which has no status line: http.server would send the
    bare file (found by tests/test_reliability_fuzz.py: b"GET\\t/event_000000.mp4")."""
    srv, data = served
    for line in (b"GET /event_000000.mp4\r\n\r\n", b"GET\t/event_000000.mp4\r\n\r\n"):
        out = raw(srv, line)
        assert data[:64] not in out and b"Error code: 505" in out, out[:200]
    assert get(srv, "/event_000000.mp4")[0] == 200  # HTTP/1.x is served as before
    assert srv.counts["http-0.9"] == 2


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_a_directory_or_fifo_named_like_a_clip_is_404_without_blocking_or_leaking(tmp_path: Path) -> None:
    clips = tmp_path / "c"
    clips.mkdir()
    (clips / "dir.mp4").mkdir()
    os.mkfifo(clips / "fifo.mp4")
    (clips / "event_000000.mp4").write_bytes(b"clip")
    srv = ClipServer(clips, "127.0.0.1", 0, timeout_s=5.0, max_connections=2, max_per_client=2)
    srv.start()
    try:
        before = _fds()
        t0 = time.monotonic()

        def status(path: str) -> int:
            # a 503 is a slot the last request's thread has not yet given back (two slots, loaded
            # box): asked again; a FIFO that blocked would hold both for good and fail the 4 s bound
            return wait_until(lambda: (code := get(srv, path)[0]) != 503 and code, 2.0, f"{path}: not 503")

        for _ in range(25):
            assert status("/dir.mp4") == 404
            assert status("/fifo.mp4") == 404  # opening the FIFO did not wait for a writer
        assert time.monotonic() - t0 < 4.0
        assert get(srv, "/event_000000.mp4")[2] == b"clip"
        # the handler threads close their sockets as they end
        wait_until(lambda: _fds() <= before + 2, 2.0, "the handlers' sockets closed")
        assert _fds() <= before + 2, (before, _fds())  # the probe saw one more fd per request
        assert srv.counts["not-a-clip"] == 50
    finally:
        srv.stop()


def _drip(sock: socket.socket, stop: threading.Event) -> None:
    """A slow-header client: one byte of a request head every 0.25 s, never the end."""
    head = b"GET /event_000000.mp4 HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 10_000
    for b in head:
        if stop.wait(0.25):
            return
        try:
            sock.send(bytes([b]))
        except OSError:
            return


@pytest.mark.integration  # real-time: waits out a 1.2 s request deadline on loopback
def test_slow_header_clients_cannot_hold_the_slots(tmp_path: Path) -> None:
    """The probe's attack: 8 connections from one address, each dripping header bytes faster than
    the read timeout. They get at most max_per_client slots, and lose them at the deadline."""
    clips = tmp_path / "c"
    clips.mkdir()
    (clips / "event_000000.mp4").write_bytes(b"clip")
    srv = ClipServer(clips, "127.0.0.1", 0, timeout_s=1.2, max_connections=4, max_per_client=2)
    srv.start()
    stop = threading.Event()
    slow = [socket.create_connection(("127.0.0.1", srv.port), timeout=5) for _ in range(8)]
    drips = [threading.Thread(target=_drip, args=(s, stop), daemon=True) for s in slow]
    try:
        for t in drips:
            t.start()
        # the 8 are in: 2 admitted (max_per_client), 6 refused at once
        wait_until(lambda: srv.counts["busy-client"] == 6, 1.0, "six of the eight refused")
        # another address on the loopback net: served at once while the 8 drip
        other = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5, source_address=("127.0.0.2", 0))
        other.request("GET", "/event_000000.mp4")
        r = other.getresponse()
        assert (r.status, r.read()) == (200, b"clip")
        other.close()
        t0 = time.monotonic()
        for s in slow:  # 6 got 503 at once; the 2 admitted are cut at the deadline, dripping or not
            s.settimeout(5)
            out = b""
            try:
                while chunk := s.recv(4096):
                    out += chunk
            except ConnectionResetError:
                pass
            assert out == b"" or out.startswith(b"HTTP/1.0 503"), out[:80]
        assert time.monotonic() - t0 < 3.0, "the deadline did not cut the dripping clients"
        assert srv.counts["busy-client"] == 6 and srv.counts["deadline"] == 2, srv.counts
        assert get(srv, "/event_000000.mp4")[2] == b"clip"  # the same address is served again
    finally:
        stop.set()
        for s in slow:
            s.close()
        srv.stop()
