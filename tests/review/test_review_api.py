"""The review app over real HTTP (uvicorn on 127.0.0.1): auth, CSRF, traversal, race."""

from __future__ import annotations

import re
import threading

import httpx
import pytest

from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.security import add_reviewer

ALL_PASS = {k: "pass" for k in DIMENSION_KEYS}
CSRF_RE = re.compile(r'name="csrf_token" value="([^"]+)"')


def login(url: str, name: str, password: str) -> tuple[httpx.Client, str]:
    c = httpx.Client(base_url=url, follow_redirects=False, timeout=20)
    page = c.get("/login")
    assert page.status_code == 200
    r = c.post("/login", data={"name": name, "password": password,
                               "csrf_token": CSRF_RE.search(page.text).group(1)})
    assert r.status_code == 303 and r.headers["location"] == "/", r.text
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie
    home = c.get("/")
    assert home.status_code == 200
    return c, CSRF_RE.search(home.text).group(1)


def raw_request(url: str, method: str, path: str, headers: dict[str, str]) -> tuple[int, bytes]:
    """Send ``path`` byte for byte (httpx would normalise ``..`` segments away)."""
    import http.client

    host, port = url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=20)
    conn.request(method, path, headers=headers)
    resp = conn.getresponse()
    body = resp.read()
    conn.close()
    return resp.status, body


def item_id(c: httpx.Client, episode: str) -> int:
    items = c.get("/api/items", params={"status": "all"}).json()["items"]
    return next(i["id"] for i in items if i["episode_id"] == episode)


def test_login_list_lease_edit_approve_reject(server) -> None:
    c, csrf = login(server.url, "alice", "alice-password")
    h = {"X-CSRF-Token": csrf}
    listing = c.get("/api/items").json()
    assert [i["cluster_size"] for i in listing["items"]] == [3, 3, 1]
    assert listing["progress"] == {"total": 3, "done": 0, "pending": 3, "approved": 0,
                                   "rejected": 0}
    queue = c.get("/")
    assert "g1/0" in queue.text and 'class="bar"' in queue.text
    i0, i1, i2 = (item_id(c, f"g1/{k}") for k in range(3))
    lease = c.post(f"/api/items/{i0}/lease", headers=h)
    assert lease.status_code == 200 and lease.json()["item"]["lease_owner"] == "alice"
    one = c.get(f"/api/items/{i0}").json()
    assert one["videos"][0]["from_s"] == 0.0 and one["videos"][0]["to_s"] == pytest.approx(2.0)
    # edit + approve -> corrected
    steps = list(one["draft_steps"].values())
    steps[0] = "Move the gripper straight above the red cube."
    r = c.post(f"/api/items/{i0}/decision", headers=h, json={
        "action": "approve", "version": one["version"], "steps": steps,
        "verdicts": {**ALL_PASS, "motion_direction": "fail"}, "note": "direction"})
    assert r.status_code == 200 and r.json()["item"]["decision"] == "corrected"
    assert r.json()["item"]["final_steps"]["Step1"] == steps[0]
    # approve as drafted, through the HTML form
    page = c.get(f"/items/{i1}")
    assert page.status_code == 200 and "Temporal order" in page.text
    version = re.search(r'name="version" value="(\d+)"', page.text).group(1)
    form = {"csrf_token": csrf, "version": version, "action": "approve", "note": "",
            "steps": list(c.get(f"/api/items/{i1}").json()["draft_steps"].values()),
            **{f"verdict_{k}": "pass" for k in DIMENSION_KEYS}}
    r = c.post(f"/items/{i1}/decision", data=form)
    assert r.status_code == 303 and r.headers["location"].startswith("/next")
    assert c.get(f"/api/items/{i1}").json()["decision"] == "approved"
    # reject with a note
    r = c.post(f"/api/items/{i2}/decision", headers=h, json={
        "action": "reject", "version": 1, "verdicts": {**ALL_PASS, "hallucinated_events": "fail"},
        "note": "the lift never happens"})
    assert r.status_code == 200 and r.json()["item"]["status"] == "rejected"
    dash = c.get("/api/dashboard").json()
    assert dash["sources"]["g1"] == {"pending": 0, "approved": 2, "rejected": 1}
    assert dash["reviewers"]["alice"] == {"approved": 1, "corrected": 1, "rejected": 1,
                                          "refused": 0}
    assert "alice" in c.get("/dashboard").text
    audit = c.get(f"/api/items/{i2}/audit").json()["entries"]
    assert [a["action"] for a in audit][-1] == "decision"


def test_every_route_refuses_unauthenticated(server) -> None:
    from finevla_pipeline.review.app import create_app, route_table

    routes = [(m, path) for m, path in route_table(create_app(server.store))
              if m in ("GET", "POST")]
    assert len(routes) >= 15
    anon = httpx.Client(base_url=server.url, follow_redirects=False, timeout=20)
    forged = httpx.Client(base_url=server.url, follow_redirects=False, timeout=20,
                          cookies={"finevla_session": "forged"},
                          headers={"Authorization": "Bearer not-a-token"})
    for method, path in routes:
        if path == "/login":
            continue
        url = path.replace("{item_id}", "1").replace("{camera}", "0")
        for client in (anon, forged):
            r = client.request(method, url)
            assert r.status_code in (401, 303), (method, path, r.status_code)
            if r.status_code == 303:
                assert r.headers["location"] == "/login"
            assert "g1/" not in r.text and len(r.content) < 200


def test_post_without_csrf_is_refused(server) -> None:
    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    form = {"version": "1", "action": "approve", **{f"verdict_{k}": "pass" for k in DIMENSION_KEYS}}
    assert c.post(f"/items/{i0}/decision", data=form).status_code == 403
    assert c.post(f"/items/{i0}/decision", data={**form, "csrf_token": "x" + csrf}
                  ).status_code == 403
    assert c.post(f"/api/items/{i0}/lease").status_code == 403
    assert c.post(f"/api/items/{i0}/decision", json={"action": "approve", "version": 1,
                                                     "verdicts": ALL_PASS}).status_code == 403
    assert c.post("/logout").status_code == 403
    anon = httpx.Client(base_url=server.url, follow_redirects=False)
    assert anon.post("/login", data={"name": "alice", "password": "alice-password"}
                     ).status_code == 403
    assert c.get(f"/api/items/{i0}").json()["status"] == "pending"


def test_path_traversal_gets_404_and_reads_nothing(server, monkeypatch) -> None:
    import builtins
    import pathlib

    c, csrf = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    opened: list[str] = []
    real_open = builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: (opened.append(str(f)),
                                                              real_open(f, *a, **k))[1])
    monkeypatch.setattr(pathlib.Path, "read_bytes", lambda self: opened.append(str(self)))
    bad = ["..%2F..%2F..%2Fetc%2Fpasswd", "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "..", "1%00",
           "-1", "1.0", "0x1", "%2Fetc%2Fpasswd", "1;cat", "99999"]
    hdr = {"Cookie": "; ".join(f"{k}={v}" for k, v in c.cookies.items()), "X-CSRF-Token": csrf}
    for b in bad:
        for path in (f"/items/{b}", f"/api/items/{b}", f"/items/{i0}/video/{b}",
                     f"/items/{b}/video/0", f"/api/items/{b}/audit",
                     f"/items/{i0}/video/../../../../etc/passwd"):
            code, body = raw_request(server.url, "GET", path, hdr)
            assert code == 404, (path, code)
            assert b"root:" not in body
        code, _ = raw_request(server.url, "POST", f"/api/items/{b}/lease", hdr)
        assert code == 404
    for q in ("../../etc/passwd", "/etc/passwd", "g1/../../x"):
        assert c.get("/api/items", params={"source": q}).status_code == 404
        assert c.get("/", params={"source": q}).status_code == 404
        assert c.get("/api/items", params={"status": q}).status_code == 404
    assert c.get("/next", params={"after": "../1"}).status_code == 404
    assert not [f for f in opened if "passwd" in f or "etc" in f]


def test_video_is_served_with_ranges(server) -> None:
    c, _ = login(server.url, "alice", "alice-password")
    i0 = item_id(c, "g1/0")
    full = c.get(f"/items/{i0}/video/0")
    assert full.status_code == 200 and full.headers["accept-ranges"] == "bytes"
    assert full.headers["content-type"] == "video/mp4" and full.content[4:8] == b"ftyp"
    part = c.get(f"/items/{i0}/video/0", headers={"Range": "bytes=100-199"})
    assert part.status_code == 206 and part.content == full.content[100:200]
    assert part.headers["content-range"] == f"bytes 100-199/{len(full.content)}"


def test_bearer_token_client_needs_no_csrf(server) -> None:
    token = add_reviewer(server.store, "robot-api", "robot-password", with_token=True)
    c = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"})
    assert c.get("/api/me").json() == {"name": "robot-api"}
    i1 = item_id(c, "g1/1")
    assert c.post(f"/api/items/{i1}/lease").status_code == 200


def test_two_reviewers_race_one_wins_both_audited(server) -> None:
    a, csrf_a = login(server.url, "alice", "alice-password")
    b, csrf_b = login(server.url, "bob", "bob-password-1")
    i0 = item_id(a, "g1/0")
    # both open the item: alice gets the lease, bob is told who holds it
    assert a.post(f"/api/items/{i0}/lease", headers={"X-CSRF-Token": csrf_a}).status_code == 200
    told = b.post(f"/api/items/{i0}/lease", headers={"X-CSRF-Token": csrf_b})
    assert told.status_code == 409 and "leased by alice" in told.json()["message"]
    assert "Read only: leased by alice" in b.get(f"/items/{i0}").text
    # alice's lease expires, so both may now try to save the same version at once
    server.store.release_lease(i0, "alice")
    results: dict[str, httpx.Response] = {}
    barrier = threading.Barrier(2)

    def save(name: str, c: httpx.Client, csrf: str, action: str, note: str) -> None:
        barrier.wait()
        results[name] = c.post(f"/api/items/{i0}/decision", headers={"X-CSRF-Token": csrf},
                               json={"action": action, "version": 1, "verdicts": ALL_PASS,
                                     "note": note})

    ts = [threading.Thread(target=save, args=("alice", a, csrf_a, "approve", "")),
          threading.Thread(target=save, args=("bob", b, csrf_b, "reject", "wrong object"))]
    [t.start() for t in ts]
    [t.join() for t in ts]
    codes = sorted(r.status_code for r in results.values())
    assert codes == [200, 409], {k: (v.status_code, v.text) for k, v in results.items()}
    loser = next(k for k, v in results.items() if v.status_code == 409)
    winner = "bob" if loser == "alice" else "alice"
    assert "changed since you opened it" in results[loser].json()["message"]
    assert results[loser].json()["item"]["reviewer"] == winner  # the loser is shown the winner
    audit = a.get(f"/api/items/{i0}/audit").json()["entries"]
    verdicts = [(e["actor"], e["action"]) for e in audit if e["action"].startswith("decision")]
    assert sorted(verdicts) == sorted([(winner, "decision"), (loser, "decision_refused")])
    refused = next(e for e in audit if e["action"] == "decision_refused")
    assert refused["detail"]["outcome"] == "conflict"
    # the HTML form path shows the conflict and keeps the loser's text
    page = b.post(f"/items/{i0}/decision", data={
        "csrf_token": csrf_b, "version": "1", "action": "reject", "note": "my note survives",
        **{f"verdict_{k}": "pass" for k in DIMENSION_KEYS}})
    assert page.status_code == 409 and "Not saved" in page.text and "my note survives" in page.text
