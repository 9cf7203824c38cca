"""Serve one page on the loopback interface (``encircle view`` without ``--out``).

The server binds ``127.0.0.1`` only, never another interface, and answers
``GET`` and ``HEAD`` of ``/`` (and ``/index.html``) with the page; every other
path is 404 and every other method 405. A request whose ``Host`` header is
not this loopback address (or ``localhost``) on this port is refused with 403,
so a page of another site cannot read the run through DNS rebinding. The
page carries the same Content-Security-Policy as a header as it does inline
(:data:`encircle.view.page.CONTENT_SECURITY_POLICY`).
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from ..errors import InputError
from .page import CONTENT_SECURITY_POLICY

__all__ = ["LOOPBACK", "PageServer"]

#: The only address the server listens on.
LOOPBACK = "127.0.0.1"


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def _send(self, code: int, body: bytes, kind: str = "text/plain; charset=utf-8") -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Content-Security-Policy", CONTENT_SECURITY_POLICY)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _page(self) -> None:
        port = self.server.server_address[1]
        allowed = {f"{LOOPBACK}:{port}", f"localhost:{port}"}
        if self.headers.get("Host", "") not in allowed:
            self._send(403, b"forbidden: this server answers only to its loopback address\n")
        elif self.path.split("?", 1)[0] in ("/", "/index.html"):
            self._send(200, self.server.page, "text/html; charset=utf-8")
        else:
            self._send(404, b"not found\n")

    def do_GET(self) -> None:  # the http.server name
        self._page()

    def do_HEAD(self) -> None:
        self._page()

    def _refuse(self) -> None:
        self._send(405, b"method not allowed\n")

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse

    def log_message(self, format: str, *args: Any) -> None:
        return  # the terminal shows the address, not every request


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    page: bytes


class PageServer:
    """The page ``html`` served on ``http://127.0.0.1:port/`` (``port`` 0: a free port).

    Use :meth:`start` (a background thread) or :meth:`serve_forever` (this
    thread, until interrupted), then :meth:`close`.

    Raises
    ------
    InputError
        ``port`` outside 0..65535, or the port cannot be bound (in use).
    """

    def __init__(self, html: str, port: int = 0) -> None:
        if not 0 <= port <= 65535:
            raise InputError("--port", f"got {port}, expected 0 (any free port) to 65535")
        try:
            self._server = _Server((LOOPBACK, port), _Handler)
        except OSError as exc:
            raise InputError(
                "--port", f"got {port}, which cannot be bound on {LOOPBACK} ({exc.strerror})"
            ) from None
        self._server.page = html.encode("utf-8")
        self._thread: threading.Thread | None = None

    def publish(self, html: str) -> None:
        """Serve ``html`` from now on (a server may be bound before its page is built)."""
        self._server.page = html.encode("utf-8")

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{LOOPBACK}:{self._server.server_address[1]}/"

    def start(self) -> PageServer:
        """Serve in a background thread; return self."""
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until :meth:`close` or KeyboardInterrupt."""
        self._server.serve_forever()

    def close(self) -> None:
        """Stop serving and release the port."""
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join(timeout=5.0)
        self._server.server_close()
