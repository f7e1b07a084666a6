"""A test double: a real HTTP server on 127.0.0.1 speaking OpenAI chat-completions.

Requests carry a marker ``[[name]]`` somewhere in their text; each marker has a script, a
list of behaviours consumed one per request (the last repeats):

    good / good:<n>     a valid {"Step1".."Stepn"} reply (n=3 by default)
    fenced              the same inside <think>...</think> and a ```json fence
    broken              prose that is not JSON (echoes the marker, so the repair finds it)
    stall               never answers (until the server stops)
    trickle             sends headers, then one byte per 0.3 s
    429 / 500           that status (429 with Retry-After: 0)
    401                 unauthorized (not retried)
    drop                closes the connection without a response
"""

from __future__ import annotations

import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler

from http_double import LoopbackServer

_MARK = re.compile(r"\[\[([a-z0-9_]+)\]\]")


def steps_reply(n: int, marker: str = "") -> str:
    return json.dumps({f"Step{i}": f"The right arm does movement {i} {marker}".strip()
                       for i in range(1, n + 1)})


class FakeOpenAIServer(LoopbackServer):
    def __init__(self, scripts: dict[str, list[str]] | None = None, default: str = "good"):
        self.scripts = {k: list(v) for k, v in (scripts or {}).items()}
        self.default = default
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.in_flight = 0
        self.max_in_flight = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._serve()

    def __exit__(self, *exc) -> None:
        self._stop.set()
        super().__exit__(*exc)

    def count(self, marker: str) -> int:
        return sum(1 for r in self.requests if f"[[{marker}]]" in json.dumps(r))

    def _next(self, body: dict) -> tuple[str, str]:
        text = json.dumps(body["messages"])
        m = _MARK.search(text)
        marker = m.group(1) if m else ""
        with self._lock:
            self.requests.append(body)
            script = self.scripts.get(marker)
            if not script:
                return self.default, marker
            return (script.pop(0) if len(script) > 1 else script[0]), marker

    def _handler(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args) -> None:  # keep test output quiet
                pass

            def do_POST(self) -> None:
                n = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(n))
                server.headers.append(dict(self.headers))
                with server._lock:
                    server.in_flight += 1
                    server.max_in_flight = max(server.max_in_flight, server.in_flight)
                try:
                    self._serve(body)
                finally:
                    with server._lock:
                        server.in_flight -= 1

            def _serve(self, body: dict) -> None:
                behaviour, marker = server._next(body)
                time.sleep(0.05)  # long enough for concurrent requests to overlap
                if behaviour == "stall":
                    server._stop.wait(30)
                    return
                if behaviour == "drop":
                    self.close_connection = True
                    self.connection.close()
                    return
                if behaviour in ("429", "500", "401"):
                    self._send(int(behaviour), json.dumps({"error": {"message": behaviour}}),
                               {"Retry-After": "0"} if behaviour == "429" else {})
                    return
                if behaviour == "trickle":
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", "100000")
                    self.end_headers()
                    for _ in range(200):
                        if server._stop.wait(0.3):
                            return
                        try:
                            self.wfile.write(b" ")
                            self.wfile.flush()
                        except OSError:
                            return
                    return
                if behaviour.startswith("good"):
                    k = int(behaviour.split(":")[1]) if ":" in behaviour else 3
                    content = steps_reply(k, f"[[{marker}]]" if marker else "")
                elif behaviour == "fenced":
                    content = ("<think>The user wants {\"Step1\": maybe}</think>\nHere you go:\n"
                               f"```json\n{steps_reply(3)}\n```\nDone.")
                elif behaviour == "broken":
                    content = f"Sure! Step1 is the arm moving [[{marker}]], then Step2 ..."
                else:
                    raise AssertionError(f"unknown behaviour {behaviour!r}")
                reply = {"id": "x", "object": "chat.completion", "model": body.get("model"),
                         "choices": [{"index": 0, "finish_reason": "stop",
                                      "message": {"role": "assistant", "content": content}}],
                         "usage": {"prompt_tokens": 100, "completion_tokens": 20,
                                   "total_tokens": 120}}
                self._send(200, json.dumps(reply), {})

            def _send(self, code: int, payload: str, extra: dict) -> None:
                data = payload.encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                for k, v in extra.items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(data)

        return Handler
