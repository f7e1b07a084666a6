"""Reviewer accounts, sessions, bearer tokens and CSRF tokens.

* Passwords: argon2id (argon2-cffi defaults), checked one at a time on a niced thread so
  a login flood cannot starve the other requests of CPU.
* Browser sessions: a random 32-byte id in an ``HttpOnly; SameSite=Strict`` cookie; only its
  sha256 is stored, with an expiry and a per-session CSRF token.
* API clients: ``Authorization: Bearer <token>``; the token is shown once by
  ``finevla review add-reviewer NAME --token`` and only its sha256 is stored.
* CSRF: every form post carries the session's token (``csrf_token`` field or
  ``X-CSRF-Token`` header), compared in constant time. The login form, which has no session
  yet, carries a token signed with the store's secret and bound to a pre-login cookie.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import functools
import hashlib
import hmac
import os
import secrets
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from itsdangerous import BadSignature, URLSafeTimedSerializer
from sqlalchemy import delete, func, select

from finevla_pipeline.review.store import AuditLog, Reviewer, ReviewStore, WebSession, utcnow

_hasher = PasswordHasher()
NAME_RE = r"^[A-Za-z0-9_.-]{2,64}$"
SESSION_HOURS = 12.0
# brute-force brake: after this many failed logins for one name within the window, further
# attempts for that name are refused without checking the password until the window passes
MAX_FAILED_LOGINS = 10
FAILED_LOGIN_WINDOW = dt.timedelta(minutes=15)


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def _lower_priority() -> None:
    """Linux: nice this thread only (argon2's own threads inherit it from their creator)."""
    if sys.platform == "linux":
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), ARGON2_NICE)


# one argon2 check at a time, at a lower CPU priority: a login flood then uses the CPU the
# other requests leave over instead of starving them (argon2 is CPU- and memory-bound)
ARGON2_NICE = 10
_ARGON2 = ThreadPoolExecutor(max_workers=1, thread_name_prefix="argon2",
                             initializer=_lower_priority)


def _verify(password_hash: str, password: str) -> bool:
    try:
        return _hasher.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def verify_password(password_hash: str, password: str) -> bool:
    return _ARGON2.submit(_verify, password_hash, password).result()


@dataclass(frozen=True)
class Principal:
    reviewer_id: int
    name: str
    csrf_token: str | None  # None for bearer-token clients (no cookie, no CSRF exposure)


def add_reviewer(store: ReviewStore, name: str, password: str, *, with_token: bool = False,
                 is_bot: bool = False, replace: bool = False) -> str | None:
    """Create (or with ``replace`` reset) an account; returns the bearer token if asked for.

    A reset revokes the account's browser sessions and its old API token (``with_token``
    issues a new one), so a reset locks out whoever held the old credentials.
    """
    import re

    if not re.match(NAME_RE, name):
        raise ValueError(f"reviewer name {name!r}: use 2-64 letters, digits, '_', '.', '-'")
    if len(password) < 8 and not is_bot:
        raise ValueError(f"password for {name!r}: at least 8 characters, got {len(password)}")
    token = secrets.token_urlsafe(32) if with_token else None
    with store.session() as s:
        rv = s.scalar(select(Reviewer).where(Reviewer.name == name))
        if rv is not None and not replace:
            raise ValueError(f"reviewer {name!r} already exists (use --reset to change it)")
        if rv is None:
            rv = Reviewer(name=name, password_hash="", is_bot=is_bot)
            s.add(rv)
        rv.password_hash = hash_password(password)
        rv.active = True
        if replace or token:
            rv.token_hash = sha256(token) if token else None
        if replace and rv.id is not None:
            s.execute(delete(WebSession).where(WebSession.reviewer_id == rv.id))
        store.audit(s, "cli", "reset_reviewer" if replace else "add_reviewer", name=name,
                    token=bool(token))
        s.commit()
    return token


def ensure_bot(store: ReviewStore, name: str) -> None:
    """An account for an automated reviewer that cannot log in (random password)."""
    with store.session() as s:
        if s.scalar(select(Reviewer).where(Reviewer.name == name)) is not None:
            return
    add_reviewer(store, name, secrets.token_urlsafe(32), is_bot=True)


def _recent_failures(s, name: str) -> int:
    since = utcnow() - FAILED_LOGIN_WINDOW
    return int(s.scalar(select(func.count()).select_from(AuditLog).where(
        AuditLog.actor == name, AuditLog.action == "login_failed", AuditLog.at >= since)) or 0)


def login(store: ReviewStore, name: str, password: str) -> tuple[str, Principal] | None:
    """Check credentials; on success create a session and return (cookie value, principal).

    Every attempt costs one argon2 verification (unknown, inactive and bot accounts, and
    throttled names, are checked against a dummy hash), so the time taken tells neither
    which names exist nor which are throttled.
    """
    name = name[:64]
    with store.session() as s:
        if _recent_failures(s, name) >= MAX_FAILED_LOGINS:
            verify_password(_dummy_hash(), password)  # same cost: the time tells nothing
            store.audit(s, name, "login_throttled")
            s.commit()
            return None
        rv = s.scalar(select(Reviewer).where(Reviewer.name == name))
        usable = rv is not None and rv.active and not rv.is_bot
        checked = verify_password(rv.password_hash if usable and rv else _dummy_hash(), password)
        ok = usable and checked
        store.audit(s, name, "login" if ok else "login_failed")
        if not ok:
            s.commit()
            return None
        assert rv is not None
        sid, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        s.execute(delete(WebSession).where(WebSession.expires < utcnow()))
        s.add(WebSession(id_hash=sha256(sid), reviewer_id=rv.id, csrf_token=csrf,
                         expires=utcnow() + dt.timedelta(hours=SESSION_HOURS)))
        s.commit()
        return sid, Principal(rv.id, rv.name, csrf)


@functools.cache
def _dummy_hash() -> str:
    """The hash checked for unknown accounts, made on first use (not at import: importing the
    code location would pay an argon2 hash)."""
    return hash_password("not-a-real-password")


def logout(store: ReviewStore, sid: str) -> None:
    with store.session() as s:
        s.execute(delete(WebSession).where(WebSession.id_hash == sha256(sid)))
        s.commit()


def principal_from_session(store: ReviewStore, sid: str | None) -> Principal | None:
    if not sid:
        return None
    with store.session() as s:
        ws = s.get(WebSession, sha256(sid))
        if ws is None or ws.expires < utcnow():
            return None
        rv = s.get(Reviewer, ws.reviewer_id)
        if rv is None or not rv.active:
            return None
        return Principal(rv.id, rv.name, ws.csrf_token)


def principal_from_token(store: ReviewStore, token: str | None) -> Principal | None:
    if not token:
        return None
    with store.session() as s:
        rv = s.scalar(select(Reviewer).where(Reviewer.token_hash == sha256(token)))
        if rv is None or not rv.active:
            return None
        return Principal(rv.id, rv.name, None)


def csrf_ok(expected: str | None, given: str | None) -> bool:
    return bool(expected) and bool(given) and hmac.compare_digest(str(expected), str(given))


class LoginCsrf:
    """Signed double-submit token for the login form (no session exists yet)."""

    def __init__(self, secret: str):
        self._s = URLSafeTimedSerializer(secret, salt="finevla-login")

    def issue(self) -> tuple[str, str]:
        nonce = secrets.token_urlsafe(16)
        return nonce, self._s.dumps(nonce)

    def check(self, nonce: str | None, token: str | None, max_age_s: int = 3600) -> bool:
        if not nonce or not token:
            return False
        try:
            return hmac.compare_digest(self._s.loads(token, max_age=max_age_s), nonce)
        except BadSignature:
            return False
