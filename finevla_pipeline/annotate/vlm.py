"""A client for any OpenAI-compatible chat-completions endpoint (vLLM, SGLang, hosted APIs).

- images travel as ``data:`` URLs inside ``image_url`` content parts;
- at most ``max_concurrency`` requests are in flight per client (a semaphore, so one client
  can be shared by worker threads);
- each attempt has a hard deadline of ``timeout_s`` (connect, headers and body together);
- 429, 5xx, timeouts and connection errors are retried up to ``max_retries`` times with
  exponential backoff (``Retry-After`` honoured, capped); other HTTP errors fail at once;
- successful replies are cached on disk under a key of model, sampling settings, prompt text
  and frame hashes, so re-materializing does not re-bill;
- the API key is read from the environment variable named by ``api_key_env``; it is never
  logged, never part of an error message and never part of a cache key.

:func:`extract_json` pulls one JSON object out of a reply that may carry ``<think>`` blocks,
code fences, prose, trailing commas or Python-style literals.
"""

from __future__ import annotations

import ast
import hashlib
import json
import logging
import os
import random
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import httpx

from finevla_pipeline.config import VLMSpec
from finevla_pipeline.storage import content_hash, write_json

log = logging.getLogger(__name__)
RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})
MAX_BACKOFF_S = 30.0


class VLMError(RuntimeError):
    """A request that failed for good; ``reason`` is a short, key-free explanation."""

    def __init__(self, reason: str, attempts: int = 0):
        self.reason = reason
        self.attempts = attempts
        super().__init__(reason)


class VLMConfigError(ValueError):
    pass


@dataclass(frozen=True)
class ImagePart:
    """One image of a prompt: encoded bytes plus the caption placed just before it."""

    data: bytes
    caption: str = ""
    mime: str = "image/jpeg"

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.data).hexdigest()

    def data_url(self) -> str:
        import base64

        return f"data:{self.mime};base64,{base64.b64encode(self.data).decode()}"


@dataclass(frozen=True)
class ChatRequest:
    """A system prompt, user text and images; ``followups`` are extra (role, text) turns."""

    system: str
    user: str
    images: tuple[ImagePart, ...] = ()
    followups: tuple[tuple[str, str], ...] = ()

    def messages(self) -> list[dict[str, Any]]:
        content: list[dict[str, Any]] = [{"type": "text", "text": self.user}]
        for im in self.images:
            if im.caption:
                content.append({"type": "text", "text": im.caption})
            content.append({"type": "image_url", "image_url": {"url": im.data_url()}})
        msgs = [{"role": "system", "content": self.system}, {"role": "user", "content": content}]
        msgs += [{"role": r, "content": t} for r, t in self.followups]
        return msgs

    def cache_parts(self) -> dict[str, Any]:
        return {"system": self.system, "user": self.user, "followups": list(self.followups),
                "images": [[im.caption, im.sha256] for im in self.images]}


@dataclass
class Completion:
    text: str
    prompt_tokens: int = 0
    completion_tokens: int = 0
    seconds: float = 0.0
    attempts: int = 1
    cached: bool = False


class ChatClient(Protocol):
    """What the drafting code needs from a VLM (real client or a test double)."""

    model: str

    def complete(self, request: ChatRequest) -> Completion: ...


class ResponseCache:
    """Completed replies on disk: ``<dir>/<key[:2]>/<key>.json`` (written atomically)."""

    def __init__(self, directory: str | os.PathLike[str]):
        self.dir = Path(directory)

    def _path(self, key: str) -> Path:
        return self.dir / key[:2] / f"{key}.json"

    def get(self, key: str) -> Completion | None:
        p = self._path(key)
        if not p.is_file():
            return None
        try:
            d = json.loads(p.read_text())
            return Completion(d["text"], d.get("prompt_tokens", 0),
                              d.get("completion_tokens", 0), 0.0, 0, cached=True)
        except (json.JSONDecodeError, KeyError, OSError) as err:
            log.warning("ignoring unreadable cache entry %s: %s", p, err)
            return None

    def put(self, key: str, c: Completion) -> None:
        write_json({"text": c.text, "prompt_tokens": c.prompt_tokens,
                    "completion_tokens": c.completion_tokens}, self._path(key))


def resolve_api_key(spec: VLMSpec) -> str | None:
    if not spec.api_key_env:
        return None
    key = os.environ.get(spec.api_key_env)
    if not key:
        raise VLMConfigError(f"vlm.api_key_env names {spec.api_key_env!r}, but that environment "
                             "variable is not set")
    return key


@dataclass
class _Retry(Exception):
    reason: str
    retry_after: float | None = None


@dataclass
class OpenAIChatClient:
    """The real client. ``backoff_s`` (default: the spec's) is the first retry's wait."""

    spec: VLMSpec
    cache: ResponseCache | None = None
    backoff_s: float | None = None
    model: str = field(init=False)
    _key: str | None = field(init=False, repr=False)
    _sem: threading.Semaphore = field(init=False, repr=False)
    _http: httpx.Client = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.model = self.spec.model
        if self.backoff_s is None:
            self.backoff_s = self.spec.backoff_s
        self._key = resolve_api_key(self.spec)
        self._sem = threading.Semaphore(max(1, self.spec.max_concurrency))
        t = self.spec.timeout_s
        self._http = httpx.Client(timeout=httpx.Timeout(t, connect=min(t, 10.0)),
                                  limits=httpx.Limits(max_connections=self.spec.max_concurrency))

    def __repr__(self) -> str:  # never show the key
        return f"OpenAIChatClient(base_url={self.spec.base_url!r}, model={self.model!r})"

    def close(self) -> None:
        self._http.close()

    @property
    def url(self) -> str:
        return self.spec.base_url.rstrip("/") + "/chat/completions"

    def cache_key(self, request: ChatRequest) -> str:
        return content_hash("chat-v1", self.model, self.spec.temperature, self.spec.max_tokens,
                            request.cache_parts())

    def complete(self, request: ChatRequest) -> Completion:
        key = self.cache_key(request)
        if self.cache is not None and (hit := self.cache.get(key)) is not None:
            return hit
        body = {"model": self.model, "messages": request.messages(),
                "temperature": self.spec.temperature, "max_tokens": self.spec.max_tokens}
        t0 = time.perf_counter()
        attempts, last = 0, ""
        for attempt in range(self.spec.max_retries + 1):
            attempts = attempt + 1
            try:
                with self._sem:
                    c = self._attempt(body)
                c.seconds, c.attempts = round(time.perf_counter() - t0, 3), attempts
                if self.cache is not None:
                    self.cache.put(key, c)
                return c
            except _Retry as r:
                last = r.reason
                if attempt == self.spec.max_retries:
                    break
                jitter = 0.75 + 0.5 * random.random()
                wait = min(MAX_BACKOFF_S, float(self.backoff_s or 0) * 2**attempt) * jitter
                if r.retry_after is not None:
                    wait = min(MAX_BACKOFF_S, max(wait, r.retry_after))
                log.info("vlm %s: attempt %d failed (%s); retrying in %.2fs", self.model,
                         attempts, r.reason, wait)
                time.sleep(wait)
        raise VLMError(f"gave up after {attempts} attempts: {last}", attempts)

    def _headers(self) -> dict[str, str]:
        h = {"Content-Type": "application/json"}
        if self._key:
            h["Authorization"] = f"Bearer {self._key}"
        return h

    def _attempt(self, body: dict[str, Any]) -> Completion:
        deadline = time.monotonic() + self.spec.timeout_s
        try:
            with self._http.stream("POST", self.url, json=body, headers=self._headers()) as resp:
                chunks = []
                for chunk in resp.iter_bytes():
                    chunks.append(chunk)
                    if time.monotonic() > deadline:
                        raise _Retry(f"timeout: reply not complete after {self.spec.timeout_s}s")
                raw = b"".join(chunks)
                status = resp.status_code
                retry_after = _retry_after(resp.headers.get("retry-after"))
        except httpx.TimeoutException as err:
            raise _Retry(f"timeout after {self.spec.timeout_s}s ({type(err).__name__})") from None
        except httpx.TransportError as err:
            raise _Retry(f"connection error: {type(err).__name__}: {err}") from None
        if status in RETRY_STATUS or status >= 500:
            raise _Retry(f"HTTP {status}: {_short(raw)}", retry_after)
        if status != 200:
            raise VLMError(f"HTTP {status} (not retried): {_short(raw)}", 1)
        return _parse_completion(raw)


def _retry_after(value: str | None) -> float | None:
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def _short(raw: bytes, n: int = 160) -> str:
    return raw[:n].decode("utf-8", "replace").replace("\n", " ")


def _parse_completion(raw: bytes) -> Completion:
    try:
        d = json.loads(raw)
        msg = d["choices"][0]["message"]
    except (json.JSONDecodeError, KeyError, IndexError, TypeError):
        raise _Retry(f"malformed chat-completions body: {_short(raw)}") from None
    text = msg.get("content") or ""
    if isinstance(text, list):  # content parts
        text = "".join(p.get("text", "") for p in text if isinstance(p, dict))
    usage = d.get("usage") or {}
    return Completion(str(text), int(usage.get("prompt_tokens") or 0),
                      int(usage.get("completion_tokens") or 0))


# --------------------------------------------------------------------------- JSON extraction


class JSONExtractError(ValueError):
    pass


_THINK = re.compile(r"<think>.*?</think>", re.DOTALL | re.IGNORECASE)
_FENCE = re.compile(r"```[a-zA-Z0-9_-]*\s*\n?(.*?)```", re.DOTALL)


def strip_thinking(text: str) -> str:
    """Drop ``<think>...</think>`` blocks; an unmatched ``</think>`` drops all before it, an
    unclosed ``<think>`` drops all after it."""
    t = _THINK.sub("", text)
    low = t.lower()
    if "</think>" in low:
        t = t[low.rindex("</think>") + len("</think>"):]
    low = t.lower()
    if "<think>" in low:
        t = t[:low.index("<think>")]
    return t.strip()


def balanced_objects(text: str) -> list[str]:
    """Every top-level ``{...}`` span, ignoring braces inside string literals."""
    out, depth, start, quote, esc = [], 0, -1, "", False
    for i, ch in enumerate(text):
        if quote:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == quote:
                quote = ""
            continue
        if ch in "\"'" and depth > 0:
            quote = ch
        elif ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth > 0:
            depth -= 1
            if depth == 0:
                out.append(text[start:i + 1])
    return out


def _lenient(s: str) -> Any:
    s = s.strip()
    for attempt in (s, re.sub(r",\s*([}\]])", r"\1", s),
                    re.sub(r",\s*([}\]])", r"\1", s.translate(str.maketrans("“”„", '"""')))):
        try:
            return json.loads(attempt)
        except json.JSONDecodeError:
            pass
    try:  # single quotes, True/False/None
        v = ast.literal_eval(s)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        raise JSONExtractError("not valid JSON") from None
    if not isinstance(v, dict):
        raise JSONExtractError("not a JSON object")
    return v


def extract_json(text: str) -> dict[str, Any]:
    """The first JSON object in a model reply (see the module docstring)."""
    t = strip_thinking(text or "")
    candidates = [m.group(1) for m in _FENCE.finditer(t)] + [t]
    for c in list(candidates):
        candidates += balanced_objects(c)
    for c in candidates:
        try:
            v = _lenient(c)
        except JSONExtractError:
            continue
        if isinstance(v, dict):
            return v
    preview = t[:80].replace("\n", " ")
    raise JSONExtractError(f"no JSON object in the reply (starts {preview!r})")
