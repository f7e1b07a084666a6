"""Account security: a reset revokes the old credentials, failed logins are throttled, the
login page never reflects query text."""

from __future__ import annotations

import httpx
from test_review_api import CSRF_RE, login

from finevla_pipeline.review import security
from finevla_pipeline.review.security import (
    add_reviewer,
    principal_from_session,
    principal_from_token,
)
from finevla_pipeline.review.security import login as store_login


def test_reset_revokes_sessions_and_old_token(env) -> None:
    store = env.store()
    token = add_reviewer(store, "dana", "first-password", with_token=True)
    sid, _ = store_login(store, "dana", "first-password")
    assert principal_from_session(store, sid) and principal_from_token(store, token)
    add_reviewer(store, "dana", "second-password", replace=True)
    assert principal_from_session(store, sid) is None  # the old browser session is gone
    assert principal_from_token(store, token) is None  # and so is the old API token
    assert store_login(store, "dana", "first-password") is None
    new = add_reviewer(store, "dana", "third-password", replace=True, with_token=True)
    assert principal_from_token(store, new).name == "dana"


def test_failed_logins_are_throttled_per_name(env, monkeypatch) -> None:
    store = env.store()
    add_reviewer(store, "erin", "erin-password")
    add_reviewer(store, "fay", "fay-password")
    monkeypatch.setattr(security, "MAX_FAILED_LOGINS", 3)
    for _ in range(3):
        assert store_login(store, "erin", "guess") is None
    assert store_login(store, "erin", "erin-password") is None  # throttled, even if right
    assert store_login(store, "fay", "fay-password") is not None  # other names unaffected
    actions = [a.action for a in store.audit_entries() if a.actor == "erin"]
    assert actions == ["login_failed"] * 3 + ["login_throttled"]


def test_inactive_and_bot_accounts_cannot_log_in(env) -> None:
    store = env.store()
    security.ensure_bot(store, "bot-1")
    add_reviewer(store, "gil", "gil-password")
    with store.session() as s:
        from sqlalchemy import update

        from finevla_pipeline.review.store import Reviewer

        s.execute(update(Reviewer).where(Reviewer.name == "gil").values(active=False))
        s.commit()
    assert store_login(store, "gil", "gil-password") is None
    assert store_login(store, "bot-1", "anything") is None


def test_login_page_shows_fixed_messages_only(server) -> None:
    anon = httpx.Client(base_url=server.url, follow_redirects=False, timeout=20)
    spoof = anon.get("/login", params={"error": "Session expired: call 555-0100 now"})
    assert spoof.status_code == 200 and "555-0100" not in spoof.text
    page = anon.get("/login")
    r = anon.post("/login", data={"name": "alice", "password": "nope",
                                  "csrf_token": CSRF_RE.search(page.text).group(1)})
    assert r.status_code == 303
    shown = anon.get(r.headers["location"])
    assert "Wrong name or password" in shown.text
    login(server.url, "alice", "alice-password")  # one failure does not lock alice out



def test_api_decision_body_is_typed(server) -> None:
    from test_review_api import ALL_PASS, item_id

    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    h = {"X-CSRF-Token": csrf}
    for bad in ({"version": True, "steps": None},  # a bool is not a version
                {"version": 1, "steps": [None, "Grasp it."]},  # would be saved as "None"
                {"version": 1, "steps": {"Step1": 3}}):
        r = c.post(f"/api/items/{i0}/decision", headers=h,
                   json={"action": "correct", "verdicts": ALL_PASS, **bad})
        assert r.status_code == 400, (bad, r.status_code, r.text)
    assert c.get(f"/api/items/{i0}").json()["status"] == "pending"
