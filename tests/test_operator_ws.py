"""The Cockpit Generic WebSocket (dino_explorer/companion/operator/cockpit_ws.py), read by a client that does what
Cockpit's src/libs/generic-websocket.ts does with each message, and fed hostile frames over a raw
socket (RFC 6455's own handshake example, unmasked / oversized / bad UTF-8 frames, too many clients)."""

from __future__ import annotations

import http.client
import math
import os
import re
import socket
import struct
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from dino_explorer.companion.eventlog import EventLog
from dino_explorer.companion.operator.feed import OperatorFeed
from dino_explorer.companion.operator.routes import OperatorRoutes
from dino_explorer.companion.uplink.http import ClipServer
from tests.daemon_support import wait_until

TOKEN = "pilot-token_0123456789"
KEY, ACCEPT = "dGhlIHNhbXBsZSBub25jZQ==", "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="  # RFC 6455 section 1.3


def machinize(s: str) -> str:  # src/libs/utils.ts machinizeString
    s = re.sub(r"[^a-zA-Z0-9-]", "-", s.lower().strip())
    return re.sub(r"^-+|-+$", "", re.sub(r"-+", "-", s))


def guessed_type(s: str) -> str:  # src/libs/utils-data-lake.ts guessedTypeFromString
    v = s.lower()
    if v in ("true", "false"):
        return "boolean"
    try:
        ok = s.strip() != "" and not math.isnan(float(s))  # JavaScript's Number() on these strings
    except ValueError:
        ok = False
    return "number" if ok else "string"


class CockpitLake:
    """parseAndInjectMessage: trim, split at the first '=', external/<machinized>, type locked by
    the first value (a quoted value: string)."""

    def __init__(self) -> None:
        self.types: dict[str, str] = {}
        self.values: dict[str, object] = {}
        self.invalid: list[str] = []

    def inject(self, message: str) -> None:
        m = message.strip()
        if "=" not in m or not m.split("=", 1)[0].strip():
            self.invalid.append(m)
            return
        name, value = m.split("=", 1)
        quoted = len(value) >= 2 and value[0] == value[-1] and value[0] in "\"'"
        if quoted:
            value = value[1:-1]
        vid = "external/" + machinize(name.strip())
        t = self.types.setdefault(vid, "string" if quoted else guessed_type(value))
        self.values[vid] = float(value) if t == "number" else value


@pytest.fixture
def served(tmp_path: Path):
    events = EventLog(tmp_path / "events.jsonl")
    feed = OperatorFeed(events, tmp_path / "clips", {})
    srv = ClipServer(
        tmp_path / "clips",
        "127.0.0.1",
        0,
        token=TOKEN,
        timeout_s=2.0,
        max_connections=4,
        routes=OperatorRoutes(feed, 4).routes(),
    )
    srv.start()
    yield srv, feed
    feed.close()
    srv.stop()
    events.close()


def test_cockpit_reads_surprise_threshold_and_count(served) -> None:
    srv, feed = served
    feed.step(0, 0.0, 1.0, 0.75, float("nan"))  # threshold not known yet: it must not be sent
    feed.status(link="connected")
    lake = CockpitLake()
    with connect(f"ws://127.0.0.1:{srv.port}/ws?token={TOKEN}", open_timeout=5) as ws:
        for _ in range(6):  # one push (3 variables) and more
            msg = ws.recv(timeout=5)
            assert isinstance(msg, str) and "\n" not in msg  # one variable per message
            lake.inject(msg)
        feed.step(1, 0.2, 2.0, 1.25, 0.5)
        ws.send("hello")  # Cockpit sends nothing; anything sent is ignored
        end = time.monotonic() + 5
        while lake.values.get("external/dino-threshold") != 0.5 and time.monotonic() < end:
            lake.inject(ws.recv(timeout=5))
    assert not lake.invalid
    assert lake.types == {
        "external/dino-surprise": "number",
        "external/dino-threshold": "number",
        "external/dino-triggers": "number",
        "external/dino-link": "string",
    }
    assert lake.values == {
        "external/dino-surprise": 1.25,
        "external/dino-threshold": 0.5,
        "external/dino-triggers": 0.0,
        "external/dino-link": "connected",
    }


def test_socket_needs_the_token_and_a_handshake(served) -> None:
    srv, _ = served
    for query in ("", "?token=wrong-token-000000000"):  # (the refusal is HTTP/1.0, as all of http.server's)
        with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
            s.sendall(
                (
                    f"GET /ws{query} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    f"Sec-WebSocket-Key: {KEY}\r\nSec-WebSocket-Version: 13\r\n\r\n"
                ).encode()
            )
            assert re.match(rb"HTTP/1\.[01] 401 ", s.recv(4096))
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(f"GET /ws?token={TOKEN} HTTP/1.1\r\nHost: x\r\n\r\n".encode())  # no upgrade
        assert re.match(rb"HTTP/1\.1 (400|426) ", s.recv(4096))


def open_raw(srv: ClipServer) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
    s.sendall(
        (
            f"GET /ws?token={TOKEN} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {KEY}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101 ") and f"Sec-WebSocket-Accept: {ACCEPT}".encode() in head
    return s


def frame(opcode: int, payload: bytes, mask: bool = True) -> bytes:
    n = len(payload)
    head = bytes([0x80 | opcode])
    bit = 0x80 if mask else 0
    head += bytes([bit | n]) if n < 126 else bytes([bit | 126]) + struct.pack("!H", n)
    if not mask:
        return head + payload
    key = os.urandom(4)
    return head + key + bytes(b ^ key[i % 4] for i, b in enumerate(payload))


def close_code(s: socket.socket) -> int | None:
    """Read the server's frames up to its close frame: its status code (None: closed without one)."""
    buf = b""
    while True:
        while len(buf) < 2 or len(buf) < 2 + (buf[1] & 0x7F):
            chunk = s.recv(4096)
            if not chunk:
                return None
            buf += chunk
        op, n = buf[0] & 0x0F, buf[1] & 0x7F
        assert not buf[1] & 0x80 and n < 126  # the server does not mask; its frames are small
        payload, buf = buf[2 : 2 + n], buf[2 + n :]
        if op == 0x8:
            return struct.unpack("!H", payload[:2])[0]


@pytest.mark.parametrize(
    "bad, code",
    [
        (frame(0x1, b"dino=1", mask=False), 1002),  # a client frame must be masked
        (frame(0x1, b"x" * 5000), 1009),  # larger than the socket takes
        (frame(0x1, b"\xff\xfe\xfd"), 1007),  # text that is not UTF-8
        (frame(0x3, b"?"), 1002),  # a reserved opcode
        (b"\x0f" * 40, 1002),  # junk
    ],
    ids=["unmasked", "oversized", "not-utf8", "reserved-opcode", "junk"],
)
def test_bad_frames_close_with_the_rfc_code(served, bad: bytes, code: int) -> None:
    srv, _ = served
    with open_raw(srv) as s:
        s.sendall(bad)
        assert close_code(s) == code
    with connect(f"ws://127.0.0.1:{srv.port}/ws?token={TOKEN}", open_timeout=5) as ws:  # still serving
        assert ws.recv(timeout=5).startswith("dino-")


def test_a_clean_close_and_the_shutdown_close(served) -> None:
    srv, feed = served
    with open_raw(srv) as s:
        s.sendall(frame(0x8, struct.pack("!H", 1000)))
        assert close_code(s) == 1000
    with connect(f"ws://127.0.0.1:{srv.port}/ws?token={TOKEN}", open_timeout=5) as ws:
        ws.recv(timeout=5)
        feed.close()
        with pytest.raises(ConnectionClosed) as exc:
            while True:
                ws.recv(timeout=5)
        assert exc.value.rcvd is not None and exc.value.rcvd.code == 1001


def test_sockets_are_capped_below_the_connection_cap(served) -> None:
    """max_connections 4: two sockets at most, so the page and clip downloads still get through."""
    srv, _ = served
    url = f"ws://127.0.0.1:{srv.port}/ws?token={TOKEN}"
    with connect(url, open_timeout=5), connect(url, open_timeout=5):
        with pytest.raises(InvalidStatus, match="503"), connect(url, open_timeout=5):
            pass
        c = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
        c.request("GET", f"/api/feed?token={TOKEN}")
        assert c.getresponse().status == 200
        c.close()
    assert wait_until(lambda: srv.routes["/ws"].serve.__self__.open == 0, 5.0)  # type: ignore[attr-defined]
