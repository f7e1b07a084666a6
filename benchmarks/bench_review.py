"""The review server under load (issue 12 targets), over real HTTP on 127.0.0.1.

    .venv/bin/python benchmarks/bench_review.py [--items 200] [--gets 2000] [--clients 8]

The server (uvicorn + ``create_app`` on a SQLite store under a temporary directory, one
process) runs in a subprocess; the clients are threads with their own httpx connections.

1. ``/api/me`` latency with the server idle (the peer), then while 4 clients flood
   ``/login`` with wrong passwords (each attempt costs one argon2 check); the ratio loaded /
   idle p95 is printed beside the 50 ms target.
2. ``--gets`` authenticated GETs (``/api/me``, ``/api/items``, ``/api/items/{id}``, bearer
   token) from ``--clients`` clients: errors and p50/p95.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

SERVER = """
import json, sys
import uvicorn
from finevla_pipeline.review.app import create_app
from finevla_pipeline.review.security import add_reviewer
from finevla_pipeline.review.store import Item, ReviewStore

db, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
store = ReviewStore(db)
with store.session() as s:
    for i in range(n):
        steps = {f"Step{k + 1}": f"Step {k + 1} of episode {i}: move the gripper." for k in range(4)}
        s.add(Item(source="bench", episode_id=f"bench/{i}", episode_index=i, task="t",
                   draft_steps_json=json.dumps(steps), draft_hash=str(i)))
    s.commit()
token = add_reviewer(store, "alice", "alice-password", with_token=True)
print(token, flush=True)
uvicorn.run(create_app(store), host="127.0.0.1", port=port, log_level="warning",
            lifespan="off")
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))] if xs else float("nan")


def _me_latencies(url: str, token: str, n: int) -> list[float]:
    out = []
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                      timeout=120) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            r = c.get("/api/me")
            out.append((time.perf_counter() - t0) * 1000)
            assert r.status_code == 200, r.text
    return out


def _flood(url: str, stop: threading.Event, counter: list[int], k: int) -> None:
    import re

    with httpx.Client(base_url=url, follow_redirects=False, timeout=60) as c:
        while not stop.is_set():
            try:
                page = c.get("/login")
                csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
                c.post("/login", data={"name": f"mallory{k}-{counter[0] % 50}",
                                       "password": "wrong-password", "csrf_token": csrf})
            except httpx.HTTPError:
                return
            counter[0] += 1


def login_flood(url: str, token: str, n: int) -> dict:
    stop, counter = threading.Event(), [0]
    flooders = [threading.Thread(target=_flood, args=(url, stop, counter, k), daemon=True)
                for k in range(4)]
    [t.start() for t in flooders]
    time.sleep(1.0)  # let the flood build up
    t0 = time.perf_counter()
    try:
        loaded = _me_latencies(url, token, n)
    finally:
        stop.set()
    seconds = time.perf_counter() - t0
    [t.join(timeout=60) for t in flooders]
    return {"me_p50_ms": statistics.median(loaded), "me_p95_ms": _pct(loaded, 0.95),
            "logins_per_s": counter[0] / (seconds + 1.0)}


def _get_worker(url: str, token: str, paths: list[str], out: list, errors: list) -> None:
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                      timeout=60) as c:
        for p in paths:
            t0 = time.perf_counter()
            try:
                r = c.get(p)
                ok = r.status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append((time.perf_counter() - t0) * 1000)
            if not ok:
                errors.append(p)


def many_gets(url: str, token: str, n: int, clients: int, items: int) -> dict:
    ids = httpx.get(url + "/api/items", params={"status": "all"},
                    headers={"Authorization": f"Bearer {token}"}).json()["items"]
    pool = ["/api/me", "/api/items?status=all"] + [f"/api/items/{i['id']}" for i in ids[:50]]
    paths = [pool[k % len(pool)] for k in range(n)]
    lat: list[float] = []
    errors: list[str] = []
    threads = [threading.Thread(target=_get_worker, args=(url, token, paths[k::clients], lat,
                                                          errors)) for k in range(clients)]
    t0 = time.perf_counter()
    [t.start() for t in threads]
    [t.join() for t in threads]
    wall = time.perf_counter() - t0
    return {"requests": len(lat), "errors": len(errors), "p50_ms": statistics.median(lat),
            "p95_ms": _pct(lat, 0.95), "requests_per_s": len(lat) / wall}


def measure(repo: Path, args: argparse.Namespace) -> dict:
    """All three measurements against a server running ``repo``'s code."""
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="bench_review_") as tmp:
        proc = subprocess.Popen([sys.executable, "-c", SERVER, str(Path(tmp) / "r.sqlite"),
                                 str(port), str(args.items)], stdout=subprocess.PIPE, text=True,
                                cwd=repo, env={**os.environ, "PYTHONPATH": str(repo)})
        try:
            assert proc.stdout is not None
            token = proc.stdout.readline().strip()
            for _ in range(300):
                try:
                    httpx.get(url + "/login", timeout=1)
                    break
                except httpx.HTTPError:
                    time.sleep(0.1)
            idle = _me_latencies(url, token, args.me)
            flood = login_flood(url, token, args.me)
            gets = many_gets(url, token, args.gets, args.clients, args.items)
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    idle_p95 = _pct(idle, 0.95)
    return {"idle": {"me_p50_ms": statistics.median(idle), "me_p95_ms": idle_p95},
            "login_flood": flood, "gets": gets,
            "flood_over_idle_p95": flood["me_p95_ms"] / idle_p95}


def _report(name: str, r: dict, clients: int) -> None:
    f, g = r["login_flood"], r["gets"]
    print(f"[{name}] /api/me p95: idle {r['idle']['me_p95_ms']:.1f} ms, under a 4-client login "
          f"flood {f['me_p95_ms']:.1f} ms ({r['flood_over_idle_p95']:.2f}x idle; target "
          f"< 50 ms); {f['logins_per_s']:.1f} logins/s")
    print(f"[{name}] {g['requests']} GETs from {clients} clients: {g['errors']} errors, "
          f"p50 {g['p50_ms']:.1f} ms, p95 {g['p95_ms']:.1f} ms, {g['requests_per_s']:.0f} req/s")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--items", type=int, default=200)
    ap.add_argument("--gets", type=int, default=2000)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--me", type=int, default=200, help="/api/me requests per measurement")
    ap.add_argument("--baseline-repo", type=Path, default=None,
                    help="also measure a server from another checkout (e.g. a `git worktree` "
                         "of an older commit) in the same run, for a ratio")
    args = ap.parse_args()
    results = {"cpu_count": os.cpu_count(), "this": measure(REPO, args)}
    if args.baseline_repo:
        results["baseline"] = measure(args.baseline_repo.resolve(), args)
    print(json.dumps(results, indent=2))
    _report("this", results["this"], args.clients)
    if "baseline" in results:
        _report("baseline", results["baseline"], args.clients)
        b, t = results["baseline"], results["this"]
        print(f"baseline / this: flood p95 {b['login_flood']['me_p95_ms'] / t['login_flood']['me_p95_ms']:.2f}x, "
              f"GET p95 {b['gets']['p95_ms'] / t['gets']['p95_ms']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
