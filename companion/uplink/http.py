"""Read-only HTTP server of the clip directory, for CAMERA_IMAGE_CAPTURED's ``file_url``, and of
the exact paths another part registers as :class:`Route`\\ s (the operator page,
companion/operator/routes.py: each says whether it needs the token and which methods it takes).

Stdlib ``ThreadingHTTPServer`` with a hostile network in mind:

- only ``GET``/``HEAD`` of ``*.mp4`` files directly in the clip directory: one path component,
  no NUL or control characters, no dot files, no ``.part`` files (clips being written); a
  symlink is refused (``O_NOFOLLOW``, and the resolved path must be in the directory), so
  nothing outside the directory can be reached; no directory listing;
- single byte ranges (``Range: bytes=a-b`` / ``a-`` / ``-n`` -> 206 with ``Content-Range``,
  416 when unsatisfiable, ``If-Range`` against the ETag): a download cut by a flaky tether
  resumes where it stopped (``curl -C -``, ``wget -c``); multiple ranges get the whole file;
- a per-socket timeout (``http_timeout_s``) for reading the request and writing the answer,
  and at most ``http_max_connections`` at once (the rest get 503 at once, no thread);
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
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote

from companion.errors import UserError

log = logging.getLogger(__name__)

FILE_URL_MAX = 205  # CAMERA_IMAGE_CAPTURED.file_url: char[205]
TOKEN_RE = re.compile(r"^[A-Za-z0-9._~-]{16,128}$")  # URL-safe: it may travel in the file_url query
_RANGE_RE = re.compile(r"^bytes=(\d*)-(\d*)$")


def parse_range(header: str | None, size: int) -> tuple[int, int] | str | None:
    """A ``Range`` header against a file of ``size`` bytes (RFC 9110 section 14): ``(first,
    last)`` inclusive, ``"unsatisfiable"`` (416), or None (absent, invalid or several ranges:
    the whole file, as the RFC allows)."""
    if not header:
        return None
    m = _RANGE_RE.match(header.strip().replace(" ", ""))
    if m is None or (not m[1] and not m[2]):
        return None
    if not m[1]:  # suffix: the last n bytes
        n = int(m[2])
        return (max(0, size - n), size - 1) if n > 0 and size > 0 else "unsatisfiable"
    first = int(m[1])
    if m[2] and int(m[2]) < first:
        return None  # invalid: ignored
    if first >= size:
        return "unsatisfiable"
    return first, min(int(m[2]), size - 1) if m[2] else size - 1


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


@dataclass(frozen=True)
class Route:
    """A path served by another part (the operator page, companion/operator/routes.py):
    ``serve(handler, query, body)`` answers it; ``public`` ones need no token."""

    serve: Callable[[BaseHTTPRequestHandler, str, bool], None]
    public: bool = False
    methods: tuple[str, ...] = ("GET", "HEAD")


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64  # listen backlog: a burst gets its 503s at once, not SYN retries

    def __init__(self, addr: tuple[str, int], owner: ClipServer, max_connections: int) -> None:
        self.owner = owner
        self.slots = threading.BoundedSemaphore(max_connections)
        super().__init__(addr, _ClipHandler)

    def process_request(self, request, client_address) -> None:  # accept thread
        if not self.slots.acquire(blocking=False):
            self.owner.count("busy", f"more than {self.owner.max_connections} connections: 503")
            try:
                request.settimeout(0.5)
                request.sendall(
                    b"HTTP/1.0 503 Service Unavailable\r\nRetry-After: 2\r\n"
                    b"Content-Length: 0\r\nConnection: close\r\n\r\n"
                )
            except OSError:
                pass
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self.slots.release()
            raise

    def finish_request(self, request, client_address) -> None:  # on the request's thread
        try:
            super().finish_request(request, client_address)
        finally:
            self.slots.release()  # before the socket is closed: a client that saw the end may come again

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

    def log_message(self, format: str, *args) -> None:
        log.debug("http %s: " + format, self.client_address[0], *args)

    def log_error(self, format: str, *args) -> None:  # bad request lines, timeouts (via send_error too)
        self.server.owner.count("request", format % args)

    def _refuse(self, code: int, kind: str, why: str) -> None:
        self.server.owner.count(kind, f"{code} {why}: {self.requestline[:120]!r}")
        self.send_response(code)
        if code == 401:
            self.send_header("WWW-Authenticate", 'Bearer realm="clips"')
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
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except FileNotFoundError:
            return self._refuse(404, "missing", "no such clip")
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                return self._refuse(403, "symlink", "a symlink")
            return self._refuse(404, "missing", exc.strerror or "cannot be opened")
        with os.fdopen(fd, "rb") as fh:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                return self._refuse(404, "not-a-clip", "not a regular file")
            self._send_file(fh, st, body)
        return None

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
    ) -> None:
        """``routes``: exact paths answered by :class:`Route`\\ s instead of as clip names."""
        directory = Path(directory)
        self.routes: Mapping[str, Route] = routes or {}
        directory.mkdir(parents=True, exist_ok=True)
        self.dir = directory.resolve()
        self.token = token
        self.max_connections = max_connections
        self.timeout_s = timeout_s
        self.counts: Counter[str] = Counter()
        self._count_lock = threading.Lock()
        try:
            self.httpd = _Server((bind, port), self, max_connections)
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

    def count(self, kind: str, detail: str) -> None:
        """One WARNING per kind of bad request, then only the count."""
        with self._count_lock:
            self.counts[kind] += 1
            first = self.counts[kind] == 1
        if first:
            log.warning("clip http: %s (%s); further ones of this kind are only counted", kind, detail)

    def start(self) -> None:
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
        self.httpd.server_close()
