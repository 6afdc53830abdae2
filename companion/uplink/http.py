"""Read-only HTTP server of the clip directory (and nothing else), for CAMERA_IMAGE_CAPTURED's
``file_url``. Stdlib ``ThreadingHTTPServer``; GET/HEAD of files only, no directory listing."""

from __future__ import annotations

import functools
import logging
import socket
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from companion.errors import UserError

log = logging.getLogger(__name__)


class _ClipHandler(SimpleHTTPRequestHandler):
    def list_directory(self, path):  # type: ignore[override]
        self.send_error(403, "directory listing is disabled")
        return None

    def log_message(self, format: str, *args) -> None:  # noqa: A002
        log.debug("http %s: " + format, self.address_string(), *args)


class ClipServer:
    def __init__(self, directory: Path, bind: str, port: int, url_host: str = "") -> None:
        self.dir = Path(directory).resolve()
        handler = functools.partial(_ClipHandler, directory=str(self.dir))
        try:
            self.httpd = ThreadingHTTPServer((bind, port), handler)
        except OSError as exc:
            raise UserError(f"[clips].http_bind/http_port {bind}:{port}: cannot listen ({exc.strerror})") from None
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        host = url_host or (socket.gethostname() if bind in ("0.0.0.0", "::", "") else bind)
        self.base_url = f"http://{host}:{self.port}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="clip-http", daemon=True)

    def url_for(self, name: str) -> str:
        return self.base_url + name

    def start(self) -> None:
        self._thread.start()
        log.info("serving clips from %s at %s", self.dir, self.base_url)

    def stop(self) -> None:
        if self._thread.is_alive():
            self.httpd.shutdown()
            self._thread.join(2.0)
        self.httpd.server_close()
