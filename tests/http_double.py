"""The plumbing shared by the tests' HTTP test doubles: a real ``ThreadingHTTPServer`` on
127.0.0.1 (an ephemeral port) served from a daemon thread, used as a context manager.
Subclasses build their request handler in ``_handler()`` and call ``_serve()`` once their
own state exists."""

from __future__ import annotations

import threading
from http.server import ThreadingHTTPServer
from typing import Self


class LoopbackServer:
    def _handler(self):  # pragma: no cover - every double defines its own
        raise NotImplementedError

    def _serve(self) -> None:
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self) -> Self:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
