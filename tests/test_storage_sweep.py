"""A writer SIGKILLed inside atomic_dir/atomic_path leaves its temp sibling behind; the next
write of the same target sweeps it (only ours, only abandoned or old ones)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from finevla_pipeline import storage
from finevla_pipeline.storage import atomic_dir, write_bytes

KILLED_WRITER = """
import sys, time
from pathlib import Path
from finevla_pipeline.storage import atomic_dir, atomic_path
target = Path(sys.argv[1])
with atomic_dir(target / "canonical" / "g1") as tmp:
    (tmp / "frames.parquet").write_bytes(b"half")
    with atomic_path(target / "index.parquet") as f:
        f.write_bytes(b"half")
        print("ready", flush=True)
        time.sleep(600)
"""


def _killed_writer(root: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(root)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _dot_entries(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def test_next_write_sweeps_what_a_killed_writer_left(tmp_path: Path) -> None:
    _killed_writer(tmp_path)
    canon = tmp_path / "canonical"
    assert len(_dot_entries(canon)) == 1 and len(_dot_entries(tmp_path)) == 1  # left behind
    # neighbours that are not abandoned temp siblings of the targets stay
    (canon / ".g1.backup").mkdir()  # not a name these helpers make
    (canon / ".g10.abcdefgh.tmp").mkdir()  # another target's
    (canon / ".g1.k3j4h5g6.tmp").mkdir()  # an older helper's name, but recent
    old = canon / ".g1.zz9y8x7w.tmp"  # an older helper's name, two days old
    old.mkdir()
    os.utime(old, (time.time() - 2 * 86400,) * 2)
    with atomic_dir(canon / "g1") as tmp:
        alive = _dot_entries(canon)  # our own temp dir, its process alive, survives
        (tmp / "frames.parquet").write_bytes(b"whole")
    assert (canon / "g1" / "frames.parquet").read_bytes() == b"whole"
    assert _dot_entries(canon) == [".g1.backup", ".g1.k3j4h5g6.tmp", ".g10.abcdefgh.tmp"]
    assert tmp.name in alive
    write_bytes(b"whole", tmp_path / "index.parquet")
    assert _dot_entries(tmp_path) == []


def test_a_live_writers_temp_sibling_is_kept(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        theirs = _dot_entries(tmp_path / "canonical")
        assert storage.sweep_stale_siblings(tmp_path / "canonical" / "g1") == []
        assert _dot_entries(tmp_path / "canonical") == theirs
    finally:
        proc.kill()
        proc.wait(timeout=30)
