"""A test double: a real HTTP server on 127.0.0.1 speaking OpenAI chat-completions, playing
a VLM that answers RoboFine-Bench requests (and an LLM judge).

``mode``:
    answer     VQA: the answers of ``key`` (question id -> answer string) for the ids found
               in the prompt, inside a ``<think>`` block and a ``json`` fence; captions:
               ``caption`` as {"Step1": ...}; judge: every GT fact labelled "match".
    garbage    200 with prose that holds no JSON at all
    500        HTTP 500 for every request
"""

from __future__ import annotations

import json
import re
import threading
from http.server import BaseHTTPRequestHandler

from http_double import LoopbackServer

_QID = re.compile(r"\[([^\]\s]+#q\d+)\]")


class FakeBenchVLM(LoopbackServer):
    def __init__(self, mode: str = "answer", key: dict[str, str] | None = None,
                 caption: list[str] | None = None):
        self.mode = mode
        self.key = dict(key or {})
        self.caption = list(caption or ["The arm reaches the cube.", "It grasps the cube."])
        self.requests: list[dict] = []
        self._lock = threading.Lock()
        self._serve()

    def reply(self, body: dict) -> tuple[int, str]:
        with self._lock:
            self.requests.append(body)
        if self.mode == "500":
            return 500, "upstream exploded"
        if self.mode == "garbage":
            return 200, _completion("I watched the video and it was very interesting.")
        system = body["messages"][0]["content"]
        text = _user_text(body)
        if system.startswith("You grade"):
            payload, _ = json.JSONDecoder().raw_decode(text[text.index("{"):])
            facts = payload["gt_facts"]
            labels = [{"fact_id": f["fact_id"], "label": "match", "evidence": ""} for f in facts]
            return 200, _completion(json.dumps({"facts": labels, "hallucinated_actions": []}))
        ids = _QID.findall(text)
        if ids:
            answers = {q: self.key.get(q, "A") for q in ids}
            return 200, _completion("<think>Looking at the frames.</think>\n```json\n"
                                    + json.dumps({"answers": answers}) + "\n```")
        return 200, _completion(json.dumps({f"Step{i + 1}": s
                                            for i, s in enumerate(self.caption)}))

    def _handler(self):
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:
                pass

            def do_POST(self) -> None:
                n = int(self.headers.get("Content-Length") or 0)
                status, out = fake.reply(json.loads(self.rfile.read(n)))
                data = out.encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        return Handler


def _user_text(body: dict) -> str:
    user = next(m for m in body["messages"] if m["role"] == "user")
    c = user["content"]
    if isinstance(c, str):
        return c
    return "\n".join(p["text"] for p in c if p.get("type") == "text")


def _completion(text: str) -> str:
    return json.dumps({"choices": [{"message": {"role": "assistant", "content": text}}],
                       "usage": {"prompt_tokens": 100, "completion_tokens": 20}})
