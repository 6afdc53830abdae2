"""The Cockpit "Generic WebSocket" endpoint: the surprise, threshold and trigger count as
data-lake variables.

What Cockpit expects (bluerobotics/cockpit, src/libs/generic-websocket.ts,
``parseAndInjectMessage``): every WebSocket message is ONE ``name=value`` text -- trimmed, split
at the first ``=``; the variable becomes ``external/<machinized name>``; its type is guessed from
its first value and then locked ("true"/"false" boolean, ``Number(value)`` not NaN: number, a
quoted value: string). So each variable goes in its own message, names are already machinized
(lower case, ``-``), and a number is never sent before it is finite (a first "nan" would lock the
variable to string). Cockpit sends nothing on this socket; whatever a client sends is read,
counted and ignored (read-only), and a bad frame (unmasked, oversized, bad opcode, bad UTF-8)
ends the connection with the close code RFC 6455 gives, as the ``websockets`` protocol decides.

The socket is served on the clip server's port (``GET /ws``, an ``Upgrade: websocket`` request
taken over from the HTTP handler), so the HTTP token protects it and BlueOS's extension proxy
(``/extensionv2/<name>/``, which passes the upgrade headers) reaches it. The handshake and the
framing are ``websockets``' sans-I/O protocol; this module only moves bytes and picks values.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from http.server import BaseHTTPRequestHandler

from websockets.frames import Frame, Opcode
from websockets.http11 import Request
from websockets.protocol import State
from websockets.server import ServerProtocol

from dino_explorer.companion.operator.feed import OperatorFeed

log = logging.getLogger(__name__)

PERIOD_S = 0.25  # values pushed 4 times a second
MAX_IN = 4096  # the largest message a client may send (it has nothing to say)
PREFIX = "dino-"


def lines(values: Mapping[str, float | int | str | None]) -> list[str]:
    """The ``name=value`` messages of one push: finite numbers plain, strings quoted, None left out."""
    out = []
    for name, v in values.items():
        if v is None:
            continue
        if isinstance(v, str):
            out.append(f'{PREFIX}{name}="{v}"')
        elif isinstance(v, int):
            out.append(f"{PREFIX}{name}={v}")
        else:
            out.append(f"{PREFIX}{name}={v:.6g}")
    return out


def _utf8(data: bytes | bytearray | memoryview) -> bool:
    try:
        bytes(data).decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


class CockpitSocket:
    def __init__(
        self, feed: OperatorFeed, max_clients: int, count: Callable[[str, str], None], period_s: float = PERIOD_S
    ) -> None:
        """``max_clients``: sockets at once (each holds one of the server's connections);
        ``count``: the server's one-warning-per-kind counter."""
        self.feed, self.period_s, self.count = feed, period_s, count
        self._slots = threading.BoundedSemaphore(max(1, max_clients))
        self._lock = threading.Lock()
        self.open = 0  # sockets open now
        self.ignored: Counter[str] = Counter()  # messages clients sent, by kind

    def serve(self, h: BaseHTTPRequestHandler, query: str, body: bool) -> None:
        h.close_connection = True
        proto = ServerProtocol(max_size=MAX_IN)
        # http.server has read the request; the protocol parses it again, as it came, so that its
        # own parser then reads frames (it takes the HTTP request first)
        head = [h.requestline, *(f"{k}: {v}" for k, v in h.headers.items()), "", ""]
        proto.receive_data("\r\n".join(head).encode("latin-1"))  # http.server decoded it as latin-1
        request = next((ev for ev in proto.events_received() if isinstance(ev, Request)), None)
        if request is None:  # (HTTP/1.0, say) the protocol's 400, if it made one, goes out
            self.count("ws-handshake", f"request not parsed ({proto.handshake_exc})")
            self._flush(h.connection, proto)
            return
        if not self._slots.acquire(blocking=False):
            self.count("ws-busy", "too many WebSocket clients: 503")
            proto.send_response(proto.reject(503, "Too many WebSocket clients\n"))
            self._flush(h.connection, proto)
            return
        try:
            proto.send_response(proto.accept(request))
            self._flush(h.connection, proto)
            if proto.handshake_exc is not None:
                self.count("ws-handshake", f"not a WebSocket handshake ({proto.handshake_exc})")
                return
            with self._lock:
                self.open += 1
            try:
                self._run(h.connection, proto)
            finally:
                with self._lock:
                    self.open -= 1
        except OSError as exc:  # the client went away or stopped reading (the send timeout)
            self.count("ws-io", f"{type(exc).__name__}: {exc}")
        finally:
            self._slots.release()

    def _run(self, sock: socket.socket, proto: ServerProtocol) -> None:
        next_push = 0.0
        while not self.feed.closed.is_set():
            now = time.monotonic()
            if now >= next_push and proto.state is State.OPEN:
                for line in lines(self.feed.values()):
                    proto.send_text(line.encode("utf-8"))
                next_push = now + self.period_s
            if not self._flush(sock, proto):
                return
            ready, _, _ = select.select([sock], [], [], max(0.0, next_push - time.monotonic()))
            if ready:
                data = sock.recv(65536)
                if data:
                    proto.receive_data(data)
                else:
                    proto.receive_eof()
                for ev in proto.events_received():
                    if isinstance(ev, Frame) and ev.opcode in (Opcode.TEXT, Opcode.BINARY, Opcode.CONT):
                        self.ignored[ev.opcode.name.lower()] += 1
                        if ev.opcode is Opcode.TEXT and ev.fin and not _utf8(ev.data):
                            proto.fail(1007, "invalid UTF-8")  # the protocol leaves this check to us
            if proto.state is State.CLOSED:
                if proto.close_code not in (1000, 1001):  # a bad frame, or the client vanished
                    self.count("ws-frame", f"closed with code {proto.close_code} ({proto.close_reason or '-'})")
                self._flush(sock, proto)
                return
        if proto.state is State.OPEN:  # shut-down: a proper close frame
            proto.send_close(1001, "daemon stopping")
            self._flush(sock, proto)

    @staticmethod
    def _flush(sock: socket.socket, proto: ServerProtocol) -> bool:
        """Send what the protocol has; False once it wants the TCP connection closed."""
        for chunk in proto.data_to_send():
            if chunk == b"":  # the protocol's end-of-stream marker
                return False
            sock.sendall(chunk)  # bounded by the connection's timeout ([clips] http_timeout_s)
        return proto.state is not State.CLOSED
