"""``finevla review`` subcommands through the top-level dispatcher."""

from __future__ import annotations

import io

from finevla_pipeline.cli import main
from finevla_pipeline.review.security import login


def test_cli_add_reviewer_import_status_export(env, monkeypatch, capsys, tmp_path) -> None:
    cfg = str(env.config_path)
    monkeypatch.setattr("sys.stdin", io.StringIO("s3cret-password\n"))
    assert main(["review", "--config", cfg, "add-reviewer", "carol", "--token"]) == 0
    out = capsys.readouterr().out
    assert "reviewer 'carol' created" in out and "API token (shown once):" in out
    monkeypatch.setattr("sys.stdin", io.StringIO("s3cret-password\n"))
    assert main(["review", "--config", cfg, "add-reviewer", "carol"]) == 1
    assert "already exists" in capsys.readouterr().err
    store = env.store()
    assert login(store, "carol", "s3cret-password") is not None
    assert login(store, "carol", "wrong-password") is None
    with store.session() as s:
        from sqlalchemy import select

        from finevla_pipeline.review.store import Reviewer

        h = s.scalar(select(Reviewer.password_hash).where(Reviewer.name == "carol"))
    assert h.startswith("$argon2id$")
    assert main(["review", "--config", cfg, "import", "g1"]) == 0
    assert "'inserted': 3" in capsys.readouterr().out
    assert main(["review", "--config", cfg, "import", "g1"]) == 0
    assert "'inserted': 0" in capsys.readouterr().out
    assert main(["review", "--config", cfg, "status"]) == 0
    assert '"pending": 3' in capsys.readouterr().out
    out_dir = tmp_path / "fg"
    assert main(["review", "--config", cfg, "export", "g1", "--out", str(out_dir)]) == 0
    assert (out_dir / "meta" / "info.json").is_file()
    # a re-export replaces the previous one atomically (no half-written or temporary dirs)
    assert main(["review", "--config", cfg, "export", "g1", "--out", str(out_dir)]) == 0
    assert (out_dir / "meta" / "info.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
