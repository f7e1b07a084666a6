"""Serve a built report folder on 127.0.0.1 (read-only, no directory listing)."""

from __future__ import annotations

import functools
import http.server
import threading
from pathlib import Path


class _Handler(http.server.SimpleHTTPRequestHandler):
    def list_directory(self, path):
        self.send_error(404, "no directory listing")

    def log_message(self, fmt, *args):  # keep the terminal quiet
        pass


def make_server(report_dir: str | Path, port: int = 0) -> http.server.ThreadingHTTPServer:
    """A server bound to 127.0.0.1 (``port`` 0: a free one) serving ``report_dir``."""
    d = Path(report_dir)
    if not (d / "index.html").is_file():
        raise FileNotFoundError(f"{d / 'index.html'}: no report; materialize pipeline_report "
                                "(or run `finevla report build`) first")
    handler = functools.partial(_Handler, directory=str(d))
    return http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)


def serve_in_thread(report_dir: str | Path, port: int = 0):
    """(server, url); ``server.shutdown()`` stops it."""
    srv = make_server(report_dir, port)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv, f"http://127.0.0.1:{srv.server_address[1]}/index.html"
