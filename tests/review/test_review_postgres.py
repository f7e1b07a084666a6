"""The store on a real PostgreSQL server: a private cluster started with Debian's binaries in
a temporary directory (as the ``postgres`` user when the tests run as root). Skipped, with the
reason, where no server binaries are installed (``apt-get install -y postgresql``)."""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import pytest

from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.importer import import_drafts
from finevla_pipeline.review.store import ReviewStore

ALL_PASS = {k: "pass" for k in DIMENSION_KEYS}


def _bindir() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


def _as_pg_user(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    if shutil.which("runuser") is None:
        pytest.skip("running as root without runuser: cannot start PostgreSQL as 'postgres'")
    return ["runuser", "-u", "postgres", "--", *cmd]


@pytest.fixture(scope="module")
def pg_url():
    bindir = _bindir()
    if bindir is None:
        pytest.skip("PostgreSQL server binaries not found (/usr/lib/postgresql/*/bin); "
                    "install with apt-get install -y postgresql")
    from finevla_pipeline.review.store import make_engine  # noqa: F401  (psycopg importable)

    pytest.importorskip("psycopg", reason="psycopg[binary] not installed")
    work = Path(tempfile.mkdtemp(prefix="finevla-pg-"))
    if os.geteuid() == 0:
        shutil.chown(work, "postgres")
    data, port = work / "data", _free_port()
    run = lambda cmd: subprocess.run(_as_pg_user(cmd), capture_output=True, text=True,
                                     timeout=120, check=False)
    r = run([str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "finevla",
             "--no-sync", "-E", "UTF8"])
    if r.returncode != 0:
        shutil.rmtree(work, ignore_errors=True)
        pytest.skip(f"initdb failed: {r.stderr.strip()[-300:]}")
    r = run([str(bindir / "pg_ctl"), "-D", str(data), "-l", str(work / "log"), "-w", "-t", "60",
             "-o", f"-p {port} -k {work} -c listen_addresses=127.0.0.1 -c fsync=off", "start"])
    if r.returncode != 0:
        log = (work / "log").read_text() if (work / "log").exists() else ""
        shutil.rmtree(work, ignore_errors=True)
        pytest.skip(f"PostgreSQL did not start: {r.stderr.strip()[-200:]} {log[-300:]}")
    try:
        yield f"postgresql://finevla@127.0.0.1:{port}/postgres"
    finally:
        run([str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"])
        shutil.rmtree(work, ignore_errors=True)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_postgres_store_import_lease_race(env, pg_url) -> None:
    store = ReviewStore(pg_url)
    assert store.engine.dialect.name == "postgresql"
    try:
        assert import_drafts(store, env.root, "g1").inserted == 3
        assert import_drafts(store, env.root, "g1").inserted == 0
        it = next(i for i in store.queue() if i.episode_id == "g1/0")
        assert store.acquire_lease(it.id, "alice").ok
        assert not store.acquire_lease(it.id, "bob").ok
        store.release_lease(it.id, "alice")
        results = {}
        barrier = threading.Barrier(2)

        def save(name: str, action: str) -> None:
            barrier.wait()
            results[name] = store.decide(it.id, name, action, base_version=it.version,
                                         steps=None, verdicts=ALL_PASS, note="n")

        ts = [threading.Thread(target=save, args=a) for a in (("alice", "approve"),
                                                               ("bob", "reject"))]
        [t.start() for t in ts]
        [t.join() for t in ts]
        assert sorted(r.ok for r in results.values()) == [False, True]
        assert {r.outcome for r in store.reviews(it.id)} == {"accepted", "conflict"}
        assert store.verdict_marks().keys() == {"g1"}
        assert store.dashboard()["sources"]["g1"]["pending"] == 2
        assert store.setting("secret", lambda: "s1") == store.setting("secret", lambda: "s2")
    finally:
        from finevla_pipeline.review.store import Base

        Base.metadata.drop_all(store.engine)
        store.dispose()
