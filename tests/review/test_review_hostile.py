"""The review API against hostile clients (issue 12): strict ids, huge versions, deep JSON,
oversized bodies, bad types: never a 500, nothing stored for a refused request; no lease
taken by a GET; handlers off the event loop; throttled logins cost a password check."""

from __future__ import annotations

import inspect
import json

import httpx
import pytest
from test_review_api import ALL_PASS, item_id, login, raw_request

from finevla_pipeline.review import security


def _counts(server, item: int) -> tuple[int, int]:
    return len(server.store.reviews(item)), len(server.store.audit_entries(item_id=item))


def test_only_ascii_digit_ids(server) -> None:
    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    hdr = {"Cookie": "; ".join(f"{k}={v}" for k, v in c.cookies.items()), "X-CSRF-Token": csrf}
    for bad in ("%C2%B2", "%EF%BC%91", "%D9%A1", "1%E2%80%8B", "%201", "+1", "0" * 13):
        for path in (f"/items/{bad}", f"/api/items/{bad}", f"/api/items/{bad}/audit",
                     f"/items/{i0}/video/{bad}", f"/next?after={bad}"):
            code, _ = raw_request(server.url, "GET", path, hdr)
            assert code == 404, (path, code)
        code, _ = raw_request(server.url, "POST", f"/api/items/{bad}/lease", hdr)
        assert code == 404, (bad, code)
    form = {"csrf_token": csrf, "action": "approve", "note": "",
            **{f"verdict_{k}": "pass" for k in ALL_PASS}}
    for version in ("\u00b2", "\uff11", "\u0661", "99999999999999999999"):
        r = c.post(f"/items/{i0}/decision", data={**form, "version": version})
        assert r.status_code == 422, (version, r.status_code)
    assert c.get(f"/api/items/{i0}").json()["status"] == "pending"


def test_huge_version_deep_json_and_bad_types_are_4xx(server) -> None:
    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    h = {"X-CSRF-Token": csrf, "Content-Type": "application/json"}
    url = f"/api/items/{i0}/decision"
    r = c.post(url, headers=h, json={"action": "approve", "version": 2**63,
                                     "verdicts": ALL_PASS})
    assert r.status_code == 422 and "version" in r.json()["detail"]
    deep = '{"action": "approve", "version": 1, "verdicts": ' + "[" * 100_000 + "]" * 100_000 + "}"
    r = c.post(url, headers=h, content=deep)
    assert r.status_code == 422 and "nested too deeply" in r.json()["detail"]
    corpus = [b"", b"null", b"[]", b"\"x\"", b"{", b"\xff\xfe", json.dumps({"version": -1}).encode(),
              json.dumps({"version": 1.5}).encode(), json.dumps({"version": "1"}).encode(),
              json.dumps({"version": 1, "verdicts": []}).encode(),
              json.dumps({"version": 1, "verdicts": {"x": {"y": 1}}}).encode(),
              json.dumps({"version": 1, "note": ["a"]}).encode(),
              json.dumps({"version": 1, "action": 3}).encode(),
              json.dumps({"version": 1, "steps": "Grasp."}).encode(),
              json.dumps({"version": 10**30}).encode()]
    for body in corpus:
        r = c.post(url, headers=h, content=body)
        assert r.status_code in (400, 409, 422), (body[:40], r.status_code, r.text)
    assert c.get(f"/api/items/{i0}").json()["status"] == "pending"


def test_oversized_requests_store_nothing(server) -> None:
    from finevla_pipeline.review.deps import MAX_BODY_BYTES

    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    h = {"X-CSRF-Token": csrf}
    before = _counts(server, i0)
    db = server.env.root.review_db
    size = db.stat().st_size + sum(p.stat().st_size for p in db.parent.glob("*-wal"))
    url = f"/api/items/{i0}/decision"
    huge = {"action": "reject", "version": 0, "verdicts": ALL_PASS, "note": "x" * 20_000_000}
    r = c.post(url, headers=h, json=huge)  # stale version too: refused before it is read
    assert r.status_code == 413
    for body, what in (({"note": "x" * 4001}, "note"), ({"steps": ["Grasp."] * 65}, "steps"),
                       ({"steps": ["x" * 2001]}, "steps")):
        r = c.post(url, headers=h, json={"action": "reject", "version": 1,
                                         "verdicts": ALL_PASS, "note": "n", **body})
        assert r.status_code == 422 and what in r.text, (what, r.status_code, r.text)
    form = {"csrf_token": csrf, "version": "1", "action": "reject",
            **{f"verdict_{k}": "pass" for k in ALL_PASS}}
    assert c.post(f"/items/{i0}/decision", data={**form, "note": "x" * 4001}).status_code == 422
    assert c.post(f"/items/{i0}/decision",
                  data={**form, "note": "x" * (MAX_BODY_BYTES + 1)}).status_code == 413
    assert _counts(server, i0) == before
    grown = db.stat().st_size + sum(p.stat().st_size for p in db.parent.glob("*-wal")) - size
    assert grown < 1_000_000, grown


def test_stale_version_is_refused_without_an_edit_distance(server, monkeypatch) -> None:
    from finevla_pipeline.review import store as store_mod

    calls: list[int] = []
    real = store_mod.edit_distance
    monkeypatch.setattr(store_mod, "edit_distance",  # a spy: counts, then delegates
                        lambda a, b: (calls.append(1), real(a, b))[1])
    it = server.store.queue("g1")[0]
    steps = ["Move the gripper far above the red cube."] + list(it.draft_steps.values())[1:]
    assert it.draft_steps["Step1"] == "Move the gripper above the red cube."
    res = server.store.decide(it.id, "alice", "correct", base_version=it.version + 5,
                              steps=steps, verdicts=ALL_PASS)
    assert not res.ok and res.outcome == "conflict" and calls == []
    res = server.store.decide(it.id, "alice", "correct", base_version=it.version,
                              steps=steps, verdicts=ALL_PASS)
    assert res.ok and calls == [1] and res.item.edit_distance == 1  # one word added


def test_item_page_get_takes_no_lease_the_page_posts_for_it(server) -> None:
    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    page = c.get(f"/items/{i0}")
    assert page.status_code == 200 and f'action="/items/{i0}/lease"' in page.text
    assert c.get(f"/api/items/{i0}").json()["lease_owner"] is None
    r = c.post(f"/items/{i0}/lease", data={"csrf_token": csrf})
    assert r.status_code == 303 and r.headers["location"] == f"/items/{i0}"
    assert c.get(f"/api/items/{i0}").json()["lease_owner"] == "alice"
    assert 'id="take-lease"' not in c.get(f"/items/{i0}").text
    assert c.post(f"/items/{i0}/lease", data={}).status_code == 403  # CSRF still checked
    b, csrf_b = login(server.url, "bob", "bob-password-1")
    taken = b.post(f"/items/{i0}/lease", data={"csrf_token": csrf_b})
    assert taken.status_code == 409 and "leased by alice" in taken.text


def test_handlers_run_off_the_event_loop(server) -> None:
    from finevla_pipeline.review.app import create_app

    app = create_app(server.store)
    routes = [route for r in app.routes
              for route in getattr(getattr(r, "original_router", None), "routes", [r])]
    handlers = [route.endpoint for route in routes if hasattr(route, "endpoint")]
    assert len(handlers) >= 15
    assert [h.__name__ for h in handlers if inspect.iscoroutinefunction(h)] == []


def test_throttled_login_costs_one_password_check(server, monkeypatch) -> None:
    checks: list[str] = []
    real = security.verify_password
    monkeypatch.setattr(security, "verify_password",  # a spy: counts, then delegates
                        lambda h, p: (checks.append(p), real(h, p))[1])
    for _ in range(security.MAX_FAILED_LOGINS):
        assert security.login(server.store, "alice", "wrong") is None
    assert len(checks) == security.MAX_FAILED_LOGINS
    assert security.login(server.store, "alice", "alice-password") is None  # throttled
    assert len(checks) == security.MAX_FAILED_LOGINS + 1


@pytest.mark.parametrize("path", ["/api/me", "/api/items"])
def test_no_500_for_odd_query_and_headers(server, path) -> None:
    token = security.add_reviewer(server.store, "robot-api", "robot-password", with_token=True)
    c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"})
    for params in ({"source": "\u00b2"}, {"status": "x" * 10_000}, {"source": "\x00"}):
        assert c.get(path, params=params).status_code in (200, 404)
