"""storage.py: atomic writes (temp sibling + rename) and the modes of what they write."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import polars as pl
import pytest

from finevla_pipeline.storage import atomic_dir, atomic_path, write_json, write_parquet


def _mode(p: Path) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def test_outputs_get_the_umask_mode_not_owner_only(tmp_path: Path, umask_027) -> None:
    f = write_parquet(pl.DataFrame({"a": [1]}), tmp_path / "t.parquet")
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "x").write_text("x")
    assert _mode(f) == 0o640  # 0666 & ~027; mkstemp alone would give 0600
    assert _mode(tmp_path / "d") == 0o750  # 0777 & ~027; mkdtemp alone would give 0700


def test_failed_write_keeps_the_previous_file_and_leaves_no_temp(tmp_path: Path) -> None:
    target = write_json({"v": 1}, tmp_path / "a.json")
    before = target.read_bytes()
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_atomic_dir_replaces_the_whole_directory(tmp_path: Path) -> None:
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "old").write_text("1")
    with pytest.raises(RuntimeError), atomic_dir(tmp_path / "d") as tmp:
        (tmp / "new").write_text("2")
        raise RuntimeError("killed")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["old"]
    with atomic_dir(tmp_path / "d") as tmp:
        (tmp / "new").write_text("2")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["new"]
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_atomic_dir_swaps_in_one_step_on_linux(tmp_path: Path, monkeypatch) -> None:
    """Where renameat2(RENAME_EXCHANGE) exists the swap is one call: ``path`` never goes
    missing; without it the two-rename fallback still gives the same result."""
    from finevla_policy import storage  # where the atomic writers live

    target = tmp_path / "d"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("old")
    calls = []
    real = storage._exchange

    def spy(a, b):
        ok = real(a, b)
        calls.append(ok)
        assert target.is_dir()  # right after the exchange the target is there
        return ok

    monkeypatch.setattr(storage, "_exchange", spy)
    with atomic_dir(target) as tmp:
        (tmp / "b.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert calls == [True] or storage._libc() is None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".d.")]  # no leftovers
    monkeypatch.setattr(storage, "_exchange", lambda a, b: False)  # the fallback path
    with atomic_dir(target) as tmp:
        (tmp / "c.txt").write_text("newer")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt"]
