"""Read-only HTTP server of the clip directory, for CAMERA_IMAGE_CAPTURED's ``file_url``, and of
the exact paths another part registers as :class:`Route`\\ s (the operator page,
dino_explorer/companion/operator/routes.py: each says whether it needs the token and which methods it takes).

Stdlib ``ThreadingHTTPServer`` with a hostile network in mind:

- only ``GET``/``HEAD`` of ``*.mp4`` files directly in the clip directory: one path component,
  no NUL or control characters, no dot files, no ``.part`` files (clips being written); a
  symlink is refused (``O_NOFOLLOW``, and the resolved path must be in the directory), so
  nothing outside the directory can be reached; no directory listing;
- a clip that is announced but still being recorded (its segment directory exists) gets 503
  with ``Retry-After``, not 404: it will exist once the window after its trigger has passed;
- single byte ranges (``Range: bytes=a-b`` / ``a-`` / ``-n`` -> 206 with ``Content-Range``,
  416 when unsatisfiable, ``If-Range`` against the ETag): a download cut by a flaky tether
  resumes where it stopped (``curl -C -``, ``wget -c``); multiple ranges get the whole file;
- a deadline of ``http_timeout_s`` for the whole request head (a client dripping one header byte
  at a time is cut off when it passes: :class:`_Deadlines`), the same timeout for each write of
  the answer, at most ``http_max_connections`` at once and ``http_max_per_client`` from one
  address (the rest get 503 at once, no thread): slow clients cannot hold every slot;
- only regular files are opened, without blocking (``O_NONBLOCK``: a FIFO named ``x.mp4`` does
  not hang a slot), and the descriptor is closed on every path;
- an optional token (``http_token`` or ``http_token_file``): ``Authorization: Bearer <token>``
  or ``?token=<token>``; the ``file_url`` then carries the query form;
- no tracebacks: each kind of bad request or failed connection is logged once (WARNING),
  then only counted (:attr:`ClipServer.counts`).
"""

from __future__ import annotations

import email.utils
import errno
import hmac
import logging
import os
import re
import socket
import stat
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.uplink.segments import segment_dir

log = logging.getLogger(__name__)

FILE_URL_MAX = 205  # CAMERA_IMAGE_CAPTURED.file_url: char[205]
TOKEN_RE = re.compile(r"^[A-Za-z0-9._~-]{16,128}$")  # URL-safe: it may travel in the file_url query
_RANGE_RE = re.compile(r"^bytes=(\d*)-(\d*)$")
PENDING_RETRY_S = 1  # a pending clip's segments reach the disk every SEGMENT_S = 1 s
_RANGE_DIGITS = 18  # a longer number is beyond any file (and int() of 5,000 digits raises)


def parse_range(header: str | None, size: int) -> tuple[int, int] | str | None:
    """A ``Range`` header against a file of ``size`` bytes (RFC 9110 section 14): ``(first,
    last)`` inclusive, ``"unsatisfiable"`` (416: past the end, or a ``bytes=`` value that does
    not parse), or None (absent, another unit, an inverted or several ranges: the whole file,
    as the RFC allows). Numbers longer than :data:`_RANGE_DIGITS` digits are never converted: a
    first byte that large is past the end, a last byte or a suffix that large means all of it."""
    if not header:
        return None
    spec = header.strip().replace(" ", "")
    if not spec.startswith("bytes=") or "," in spec:
        return None
    m = _RANGE_RE.match(spec)
    if m is None or (not m[1] and not m[2]):
        return "unsatisfiable"
    first_s, last_s = m[1].lstrip("0") or ("0" if m[1] else ""), m[2].lstrip("0") or ("0" if m[2] else "")
    if not first_s:  # suffix: the last n bytes
        n = size if len(last_s) > _RANGE_DIGITS else int(last_s)
        return (max(0, size - n), size - 1) if n > 0 and size > 0 else "unsatisfiable"
    if len(first_s) > _RANGE_DIGITS:
        return "unsatisfiable"
    first = int(first_s)
    last = size - 1 if not last_s or len(last_s) > _RANGE_DIGITS else int(last_s)
    if last_s and last < first:
        return None  # invalid: ignored
    if first >= size:
        return "unsatisfiable"
    return first, min(last, size - 1)


def _open_clip(path: Path) -> int:
    # O_NONBLOCK: opening a FIFO for reading would wait for a writer (regular files ignore it)
    return os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)


def read_token(token: str, token_file: str) -> str:
    """The configured token (``[clips] http_token`` or the first line of ``http_token_file``)."""
    if token and token_file:
        raise UserError("[clips] http_token and http_token_file are both set; use one")
    if token_file:
        try:
            token = Path(token_file).expanduser().read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise UserError(
                f"[clips].http_token_file {token_file}: cannot be read ({getattr(exc, 'strerror', None) or exc})"
            ) from None
    if token and not TOKEN_RE.match(token):
        where = f"the token in {token_file}" if token_file else "[clips].http_token"
        raise UserError(f"{where} must be 16-128 characters of A-Z a-z 0-9 . _ ~ -")
    return token


class _Deadlines:
    """The whole-request deadline: a connection whose request head has not arrived
    ``timeout_s`` after it was accepted is shut down by one reaper thread (the per-read socket
    timeout alone lets a client that sends a byte every few seconds hold its slot forever)."""

    def __init__(self, timeout_s: float, on_expired: Callable[[], None]) -> None:
        self.timeout_s = timeout_s
        self.on_expired = on_expired
        self._due: dict[socket.socket, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="clip-http-deadline", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def add(self, sock: socket.socket) -> None:
        with self._lock:
            self._due[sock] = time.monotonic() + self.timeout_s

    def discard(self, sock: socket.socket) -> None:
        with self._lock:
            self._due.pop(sock, None)

    def _run(self) -> None:
        tick = min(0.2, self.timeout_s / 4)
        while not self._stop.wait(tick):
            now = time.monotonic()
            with self._lock:
                late = [s for s, t in self._due.items() if t <= now]
                for s in late:
                    del self._due[s]
            for s in late:
                self.on_expired()  # counted before the client can see the end
                try:
                    s.shutdown(socket.SHUT_RDWR)  # the handler's blocked read returns: it ends
                except OSError:
                    pass


@dataclass(frozen=True)
class Route:
    """A path served by another part (the operator page, dino_explorer/companion/operator/routes.py):
    ``serve(handler, query, body)`` answers it; ``public`` ones need no token."""

    serve: Callable[[BaseHTTPRequestHandler, str, bool], None]
    public: bool = False
    methods: tuple[str, ...] = ("GET", "HEAD")


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64  # listen backlog: a burst gets its 503s at once, not SYN retries

    def __init__(self, addr: tuple[str, int], owner: ClipServer) -> None:
        self.owner = owner
        self.slots = threading.BoundedSemaphore(owner.max_connections)
        self.per_client: Counter[str] = Counter()  # open connections by client address
        self._clients_lock = threading.Lock()
        super().__init__(addr, _ClipHandler)

    def _busy(self, request: socket.socket, kind: str, why: str) -> None:
        self.owner.count(kind, why)
        try:
            request.settimeout(0.5)
            request.sendall(
                b"HTTP/1.0 503 Service Unavailable\r\nRetry-After: 2\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
            )
        except OSError:
            pass
        self.shutdown_request(request)

    def _leave(self, client: str) -> None:
        with self._clients_lock:
            self.per_client[client] -= 1
            if self.per_client[client] <= 0:
                del self.per_client[client]

    def process_request(self, request, client_address) -> None:  # accept thread
        client = str(client_address[0])
        cap = self.owner.max_per_client
        with self._clients_lock:
            over = self.per_client[client] >= cap
            if not over:
                self.per_client[client] += 1
        if over:
            return self._busy(request, "busy-client", f"more than {cap} connections from one address: 503")
        if not self.slots.acquire(blocking=False):
            self._leave(client)
            return self._busy(request, "busy", f"more than {self.owner.max_connections} connections: 503")
        self.owner.deadlines.add(request)
        try:
            super().process_request(request, client_address)
        except BaseException:
            self.owner.deadlines.discard(request)
            self.slots.release()
            self._leave(client)
            raise
        return None

    def finish_request(self, request, client_address) -> None:  # on the request's thread
        try:
            super().finish_request(request, client_address)
        finally:
            self.owner.deadlines.discard(request)
            # before the socket is closed: a client that saw the end may come again
            self.slots.release()
            self._leave(str(client_address[0]))

    def handle_error(self, request, client_address) -> None:  # instead of a traceback on stderr
        exc = sys.exc_info()[1]
        self.owner.count(type(exc).__name__, str(exc))


class _ClipHandler(BaseHTTPRequestHandler):
    server: _Server
    server_version = "dino-explorer-clips"
    sys_version = ""

    def setup(self) -> None:
        super().setup()
        # per server (StreamRequestHandler.timeout is a class attribute): reads and writes of
        # this connection give up after it
        self.connection.settimeout(self.server.owner.timeout_s)

    def parse_request(self) -> bool:
        if not super().parse_request():
            return False
        if self.request_version == "HTTP/0.9":
            # a two-word request line: http.server would answer with the bare file, no status line
            # and no headers, so neither a client nor a proxy could tell a clip from an error
            self.server.owner.count("http-0.9", f"505 HTTP/0.9 request: {self.requestline[:120]!r}")
            self.send_error(505, "HTTP/1.0 or newer needed")
            return False
        return True

    def log_message(self, format: str, *args) -> None:
        log.debug("http %s: " + format, self.client_address[0], *args)

    def log_error(self, format: str, *args) -> None:  # bad request lines, timeouts (via send_error too)
        self.server.owner.count("request", format % args)

    def _refuse(self, code: int, kind: str, why: str) -> None:
        self.server.owner.count(kind, f"{code} {why}: {self.requestline[:120]!r}")
        self._empty_answer(code, {"WWW-Authenticate": 'Bearer realm="clips"'} if code == 401 else {})

    def _empty_answer(self, code: int, headers: Mapping[str, str]) -> None:
        self.send_response(code)
        for name, value in headers.items():
            self.send_header(name, value)
        self.send_header("Content-Length", "0")
        self.send_header("Connection", "close")
        self.end_headers()

    def log_request(self, code="-", size="-") -> None:
        log.debug("http %s: %s %s", self.client_address[0], self.requestline[:200], code)

    def do_GET(self) -> None:
        self._serve(body=True)

    def do_HEAD(self) -> None:
        self._serve(body=False)

    def do_POST(self) -> None:  # only routes that are an action take it
        self._serve(body=True)

    def _serve(self, body: bool) -> None:
        owner = self.server.owner
        owner.deadlines.discard(self.connection)  # the head is in: each write has the socket timeout
        raw, _, query = self.path.partition("?")
        if not raw.startswith("/"):
            return self._refuse(400, "bad-path", "not an origin-form path")
        route = owner.routes.get(raw)
        if route is not None or self.command not in ("GET", "HEAD"):
            if route is None:  # as before routes existed: no method but GET/HEAD on clips
                return self._refuse(501, "method", f"{self.command[:10]} is not served here")
            if self.command not in route.methods:
                return self._refuse(405, "method", f"{self.command[:10]} not allowed here")
            if owner.token and not route.public and not self._authorised(query):
                return self._refuse(401, "token", "missing or wrong token")
            return route.serve(self, query, body)
        if owner.token and not self._authorised(query):
            return self._refuse(401, "token", "missing or wrong token")
        try:
            name = unquote(raw[1:], errors="strict")
        except UnicodeDecodeError:
            return self._refuse(400, "bad-path", "not UTF-8 after percent-decoding")
        if any(ord(c) < 32 or ord(c) == 127 for c in name):
            return self._refuse(400, "bad-path", "NUL or a control character")
        if not name:
            return self._refuse(403, "listing", "directory listing is disabled")
        if "/" in name or "\\" in name or name.startswith(".") or not name.endswith(".mp4"):
            return self._refuse(404, "not-a-clip", "not a clip name")
        path = owner.dir / name
        if path.resolve().parent != owner.dir:
            return self._refuse(403, "symlink", "resolves outside the clip directory")
        try:
            fd = _open_clip(path)
        except FileNotFoundError:
            if segment_dir(path).is_dir():
                return self._pending()
            try:  # the writer renames a clip into place before it removes its segment directory
                fd = _open_clip(path)
            except OSError:
                return self._refuse(404, "missing", "no such clip")
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                return self._refuse(403, "symlink", "a symlink")
            return self._refuse(404, "missing", exc.strerror or "cannot be opened")
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):  # a directory, FIFO, socket or device named *.mp4
                return self._refuse(404, "not-a-clip", "not a regular file")
            with os.fdopen(fd, "rb") as fh:
                fd = -1  # the file object owns it now
                self._send_file(fh, st, body)
        finally:
            if fd >= 0:
                os.close(fd)
        return None

    def _pending(self) -> None:
        """A clip announced but still being recorded (the window after its trigger has not passed)
        is not missing: 503 with ``Retry-After`` tells any HTTP client that it will exist and when
        to ask again, where a 404 says it is gone. Normal traffic: counted, not logged."""
        self.server.owner.count("pending", "", warn=False)
        self._empty_answer(503, {"Retry-After": str(PENDING_RETRY_S)})

    def _authorised(self, query: str) -> bool:
        token = self.server.owner.token.encode()
        auth = self.headers.get("Authorization", "")
        if auth.startswith("Bearer ") and hmac.compare_digest(auth[7:].strip().encode(), token):
            return True
        given = parse_qs(query).get("token", [""])[0]
        return bool(given) and hmac.compare_digest(given.encode(), token)

    def _send_file(self, fh, st: os.stat_result, body: bool) -> None:
        size = st.st_size
        etag = f'"{size:x}-{st.st_mtime_ns:x}"'
        modified = email.utils.formatdate(st.st_mtime, usegmt=True)
        rng = parse_range(self.headers.get("Range"), size)
        if_range = self.headers.get("If-Range")
        if rng is not None and if_range and if_range.strip() not in (etag, modified):
            rng = None  # the file changed since the first part: send it whole
        if rng == "unsatisfiable":
            self.server.owner.count("range", f"416 for {self.headers.get('Range')!r} of {size} bytes")
            self.send_response(416)
            self.send_header("Content-Range", f"bytes */{size}")
            self.send_header("Content-Length", "0")
            self.send_header("Connection", "close")
            self.end_headers()
            return
        first, last = rng if isinstance(rng, tuple) else (0, size - 1)
        self.send_response(206 if isinstance(rng, tuple) else 200)
        self.send_header("Content-Type", "video/mp4")
        self.send_header("Content-Length", str(last - first + 1))
        if isinstance(rng, tuple):
            self.send_header("Content-Range", f"bytes {first}-{last}/{size}")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("ETag", etag)
        self.send_header("Last-Modified", modified)
        self.send_header("Connection", "close")
        self.end_headers()
        if body and last >= first:
            self.connection.sendfile(fh, first, last - first + 1)  # honours the socket timeout


class ClipServer:
    def __init__(
        self,
        directory: Path,
        bind: str,
        port: int,
        url_host: str = "",
        token: str = "",
        max_connections: int = 8,
        timeout_s: float = 10.0,
        routes: Mapping[str, Route] | None = None,
        max_per_client: int = 4,
    ) -> None:
        """``routes``: exact paths answered by :class:`Route`\\ s instead of as clip names."""
        directory = Path(directory)
        self.routes: Mapping[str, Route] = routes or {}
        directory.mkdir(parents=True, exist_ok=True)
        self.dir = directory.resolve()
        self.token = token
        self.max_connections = max_connections
        self.max_per_client = max_per_client
        self.timeout_s = timeout_s
        self.counts: Counter[str] = Counter()
        self._count_lock = threading.Lock()
        late = f"no request head within {timeout_s:g} s"
        self.deadlines = _Deadlines(timeout_s, lambda: self.count("deadline", late))
        try:
            self.httpd = _Server((bind, port), self)
        except (OSError, OverflowError) as exc:
            why = getattr(exc, "strerror", None) or exc
            raise UserError(f"[clips].http_bind/http_port {bind}:{port}: cannot listen ({why})") from None
        self.port = self.httpd.server_address[1]
        self.exposed = bind in ("0.0.0.0", "::", "")
        host = url_host or (socket.gethostname() if self.exposed else bind)
        self.base_url = f"http://{host}:{self.port}/"
        longest = len(self.url_for("event_999999.mp4"))
        if longest > FILE_URL_MAX:  # CAMERA_IMAGE_CAPTURED.file_url would be cut: a URL that fails
            self.httpd.server_close()
            raise UserError(
                f"[clips] file_url would be {longest} characters, CAMERA_IMAGE_CAPTURED holds "
                f"{FILE_URL_MAX}: shorten url_host or http_token"
            )
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="clip-http", daemon=True
        )

    def url_for(self, name: str) -> str:
        return self.base_url + name + (f"?token={self.token}" if self.token else "")

    def count(self, kind: str, detail: str, warn: bool = True) -> None:
        """One WARNING per kind of bad request (none when not ``warn``: normal traffic such as a
        pending clip), then only the count."""
        with self._count_lock:
            self.counts[kind] += 1
            first = self.counts[kind] == 1
        if first and warn:
            log.warning("clip http: %s (%s); further ones of this kind are only counted", kind, detail)

    def start(self) -> None:
        self.deadlines.start()
        self._thread.start()
        addr = self.httpd.socket.getsockname()[0]  # = server_address[0], typed str (AF_INET)
        where = "every network this computer is on" if self.exposed else f"{addr} only"
        log.info(
            "serving clips from %s at %s (reachable from %s; %s)",
            self.dir,
            self.base_url,
            where,
            "token required" if self.token else "no token",
        )

    def stop(self) -> None:
        if self._thread.is_alive():
            self.httpd.shutdown()
            self._thread.join(2.0)
        self.deadlines.stop()
        self.httpd.server_close()
