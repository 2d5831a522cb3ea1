"""The monitor's web page: a small stdlib HTTP server on 127.0.0.1 (by default).

``GET /`` gives one self-contained page (page.html: inline script and style, nothing from
the network, so it works on a field laptop with no internet), with the current state
inlined so the first paint is already complete; the page then polls ``GET /state.json``
twice a second. The server runs in its own thread and only ever hands out the last state
the monitor's loop published (an immutable bytes object swapped in whole), so a slow
browser can never hold up the listener.

Why the stdlib and not aiohttp: two read-only routes to a handful of local clients need no
framework, and the monitor then installs with one small extra (rich) on top of apfd.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

PAGE_TEMPLATE = resources.files("apfd.monitor").joinpath("page.html").read_text(encoding="utf-8")
STATE_PLACEHOLDER = "/*STATE*/null"


class WebView:
    def __init__(self, host: str = "127.0.0.1", port: int = 8470) -> None:
        self._state = b"null"
        view = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (the stdlib's name)
                path = self.path.split("?", 1)[0]
                if path == "/":
                    state = view._state.decode("utf-8").replace("</", "<\\/")  # no early </script>
                    self._send(200, "text/html; charset=utf-8",
                               PAGE_TEMPLATE.replace(STATE_PLACEHOLDER, state).encode("utf-8"))
                elif path == "/state.json":
                    self._send(200, "application/json", view._state)
                else:
                    self._send(404, "text/plain; charset=utf-8", b"not found\n")

            def _send(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:  # quiet: the terminal view owns the screen
                pass

        self._server = ThreadingHTTPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(target=self._server.serve_forever, name="apfd-monitor-web", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> None:
        self._thread.start()

    def publish(self, state: dict[str, Any]) -> None:
        self._state = json.dumps(state, separators=(",", ":"), allow_nan=False).encode("utf-8")

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
