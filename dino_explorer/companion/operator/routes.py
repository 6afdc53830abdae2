"""The operator page's HTTP routes on the clip server (dino_explorer/companion/uplink/http.py :class:`Route`).

===========================  ======  ====================================================
path                         token   answer
===========================  ======  ====================================================
``/``                        yes     the page (static/index.html)
``/static/app.js`` etc.      no      the page's script, style sheet and icon (no data)
``/register_service``        no      BlueOS's service metadata (dino_explorer/companion/operator/blueos.py)
``/cockpit_extras.json``     no      Cockpit's widget and action
``/api/feed?since=N``        yes     JSON: trace after step N, recent triggers, status
``/api/thumb?seq=N``         yes     JPEG: trigger N's frame with its regions marked
``/ws``                      yes     Cockpit's Generic WebSocket (dino_explorer/companion/operator/cockpit_ws.py)
``/api/resend_captures``     yes     POST only, ``?last=N``: resend the last N captures
===========================  ======  ====================================================

Nothing from the request names a file: the static files are read once from the package, a
thumbnail is looked up by an integer in memory, a clip link is built by the page from a name the
feed checked. Query strings are parsed with a bound on their fields, integers by a pattern.
"""

from __future__ import annotations

import json
import logging
import re
import threading
from collections import Counter
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler
from importlib.resources import files
from typing import Any
from urllib.parse import parse_qs

from dino_explorer.companion.operator import blueos
from dino_explorer.companion.operator.cockpit_ws import CockpitSocket
from dino_explorer.companion.operator.feed import OperatorFeed
from dino_explorer.companion.uplink.http import Route

log = logging.getLogger(__name__)

STATIC = {  # file in dino_explorer/companion/operator/static -> its content type
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "app.css": "text/css; charset=utf-8",
    "icon.svg": "image/svg+xml",
}
# the page runs only its own script and reads only its own origin; it may be framed (BlueOS, Cockpit)
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
    "base-uri 'none'; form-action 'none'"
)
INT_RE = re.compile(r"^-?[0-9]{1,15}$")
MAX_FIELDS = 4


def send(h: BaseHTTPRequestHandler, code: int, ctype: str, data: bytes, body: bool) -> None:
    h.send_response(code)
    h.send_header("Content-Type", ctype)
    h.send_header("Content-Length", str(len(data)))
    h.send_header("Cache-Control", "no-store")
    h.send_header("X-Content-Type-Options", "nosniff")
    h.send_header("Referrer-Policy", "no-referrer")  # a token in the page's URL goes nowhere else
    h.send_header("Content-Security-Policy", CSP)
    h.send_header("Connection", "close")
    h.end_headers()
    if body and data:
        h.wfile.write(data)


def send_json(h: BaseHTTPRequestHandler, code: int, obj: Any, body: bool) -> None:
    send(h, code, "application/json", json.dumps(obj, allow_nan=False, separators=(",", ":")).encode(), body)


class OperatorRoutes:
    def __init__(self, feed: OperatorFeed, max_connections: int) -> None:
        """``max_connections``: the clip server's ([clips] http_max_connections)."""
        self.feed = feed
        self.counts: Counter[str] = Counter()
        self._count_lock = threading.Lock()
        pkg = files("dino_explorer.companion.operator") / "static"
        self.static = {name: (pkg / name).read_bytes() for name in STATIC}
        # half the server's connections at most: clip downloads and the page still get through
        self.socket = CockpitSocket(feed, max_connections // 2, self.count)

    def count(self, kind: str, detail: str) -> None:
        """One WARNING per kind of refused request, then only the count (as the clip server does)."""
        with self._count_lock:
            self.counts[kind] += 1
            first = self.counts[kind] == 1
        if first:
            log.warning("operator http: %s (%s); further ones of this kind are only counted", kind, detail)

    def routes(self) -> dict[str, Route]:
        r = {
            "/": Route(self._page("index.html")),
            "/register_service": Route(self._json(blueos.register_service), public=True),
            blueos.COCKPIT_EXTRAS: Route(self._json(blueos.cockpit_extras), public=True),
            "/api/feed": Route(self._feed),
            "/api/thumb": Route(self._thumb),
            "/ws": Route(self.socket.serve, methods=("GET",)),
            "/api/resend_captures": Route(self._resend, methods=("POST",)),
        }
        for name in STATIC:
            if name != "index.html":
                r[f"/static/{name}"] = Route(self._page(name), public=True)
        return r

    def _page(self, name: str) -> Callable[[BaseHTTPRequestHandler, str, bool], None]:
        data, ctype = self.static[name], STATIC[name]
        return lambda h, _query, body: send(h, 200, ctype, data, body)

    def _json(self, make: Callable[[], dict[str, Any]]) -> Callable[[BaseHTTPRequestHandler, str, bool], None]:
        return lambda h, _query, body: send_json(h, 200, make(), body)

    def _int_arg(self, h: BaseHTTPRequestHandler, query: str, key: str, default: int | None) -> int | None:
        """The query's integer ``key`` (``default`` when absent); None after answering 400."""
        try:
            args = parse_qs(query, max_num_fields=MAX_FIELDS, errors="strict")
        except (ValueError, UnicodeDecodeError):
            self._bad(h, f"query string not parsed or more than {MAX_FIELDS} fields")
            return None
        vals = args.get(key)
        if vals is None and default is not None:
            return default
        if vals is None or len(vals) != 1 or not INT_RE.match(vals[0]):
            self._bad(h, f"{key} must be one integer")
            return None
        return int(vals[0])

    def _bad(self, h: BaseHTTPRequestHandler, why: str) -> None:
        self.count("operator-query", f"400 {why}")
        send_json(h, 400, {"error": why}, True)

    def _feed(self, h: BaseHTTPRequestHandler, query: str, body: bool) -> None:
        since = self._int_arg(h, query, "since", -1)
        if since is not None:
            send_json(h, 200, self.feed.snapshot(since), body)

    def _thumb(self, h: BaseHTTPRequestHandler, query: str, body: bool) -> None:
        seq = self._int_arg(h, query, "seq", None)
        if seq is None:
            return
        jpeg = self.feed.thumbnail(seq)
        if jpeg is None:
            send_json(h, 404, {"error": f"no thumbnail of trigger {seq} (older, or before this start)"}, body)
        else:
            send(h, 200, "image/jpeg", jpeg, body)

    def _resend(self, h: BaseHTTPRequestHandler, query: str, body: bool) -> None:
        last = self._int_arg(h, query, "last", blueos.RESEND_LAST)
        if last is None:
            return
        queued = self.feed.request_resend(last)
        if queued is None:
            self.count("operator-busy", "429 a resend is still waiting")
            send_json(h, 429, {"error": "a resend is still waiting"}, True)
        else:
            send_json(h, 202, {"queued": queued}, True)
