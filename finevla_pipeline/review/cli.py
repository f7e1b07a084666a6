"""``finevla review ...``: reviewer accounts, draft import, the web app, oracle and export.

    finevla review add-reviewer NAME [--token] [--reset] [--password-stdin]
    finevla review serve [--host 127.0.0.1] [--port 8765]
    finevla review import [SOURCE ...]
    finevla review status
    finevla review export SOURCE [--out DIR] [--instruction raw|fg|both]

``--config PATH`` picks the pipeline config, ``--db URL`` overrides ``review.database_url``
(``sqlite:///path`` or ``postgresql://user:pass@host/db``).
"""

from __future__ import annotations

import argparse
import getpass
import sys

from finevla_pipeline.config import ConfigError, load_config


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="finevla review", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None, help="pipeline config (default: $FINEVLA_CONFIG)")
    p.add_argument("--db", default=None, help="database URL (default: from the config)")
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("add-reviewer", help="create a reviewer account (argon2-hashed password)")
    a.add_argument("name")
    a.add_argument("--token", action="store_true", help="also issue an API bearer token")
    a.add_argument("--reset", action="store_true", help="reset an existing account's password; revokes its sessions and "
                   "API token (add --token for a new one)")
    a.add_argument("--password-stdin", action="store_true", help="read the password from stdin")
    s = sub.add_parser("serve", help="run the review web app")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8765)
    s.add_argument("--secure-cookies", action="store_true",
                   help="mark cookies Secure (when served behind HTTPS)")
    i = sub.add_parser("import", help="import drafts (idempotent); sim sources get the oracle")
    i.add_argument("sources", nargs="*", help="default: every configured source")
    sub.add_parser("status", help="counts per source and reviewer")
    e = sub.add_parser("export", help="write the FG LeRobot v3.0 copy of a source dataset")
    e.add_argument("source")
    e.add_argument("--out", default=None, help="default: <data root>/export/<source>/lerobot")
    e.add_argument("--instruction", choices=("raw", "fg", "both"), default="raw",
                   help="what the dataset's `task` holds for labelled episodes: raw (original, "
                        "default), fg (the FG instruction) or both ('<task>: <FG>'); the "
                        "fg_* features are written in every mode")
    return p


def _password(args: argparse.Namespace) -> str:
    if args.password_stdin or not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\n")
    pw = getpass.getpass(f"password for {args.name}: ")
    if pw != getpass.getpass("again: "):
        raise ValueError("the two passwords differ")
    return pw


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as err:
        print(f"finevla review: {err}", file=sys.stderr)
        return 2
    from finevla_pipeline.review import pipeline as review_pipeline

    store = review_pipeline.open_store(cfg, args.db)
    try:
        return _run(args, cfg, store, review_pipeline)
    except (ValueError, KeyError, FileNotFoundError) as err:
        print(f"finevla review {args.cmd}: {err}", file=sys.stderr)
        return 1
    finally:
        store.dispose()


def _run(args: argparse.Namespace, cfg, store, review_pipeline) -> int:
    if args.cmd == "add-reviewer":
        from finevla_pipeline.review.security import add_reviewer

        token = add_reviewer(store, args.name, _password(args), with_token=args.token,
                             replace=args.reset)
        print(f"reviewer {args.name!r} {'reset' if args.reset else 'created'}")
        if token:
            print(f"API token (shown once): {token}")
        return 0
    if args.cmd == "serve":
        import uvicorn

        from finevla_pipeline.review.app import create_app

        app = create_app(store, cookie_secure=args.secure_cookies)
        print(f"review app on http://{args.host}:{args.port}/ (db: {store.engine.url!r})")
        uvicorn.run(app, host=args.host, port=args.port, log_level="info")
        return 0
    if args.cmd == "import":
        names = args.sources or [s.name for s in cfg.sources]
        for name in names:
            print(name, review_pipeline.import_source(store, cfg, cfg.source(name)))
        return 0
    if args.cmd == "status":
        import json

        print(json.dumps(store.dashboard(), indent=2, sort_keys=True))
        return 0
    if args.cmd == "export":
        from pathlib import Path

        from finevla_pipeline.review.export import export_fg_atomic

        src = cfg.source(args.source)
        out = Path(args.out) if args.out else review_pipeline.export_dir(cfg, src.name) / "lerobot"
        counts = export_fg_atomic(review_pipeline.dataset_dir(cfg, src),
                                  review_pipeline.build_verified(store, cfg, src), out,
                                  repo_id=f"finevla/{src.name}_fg",
                                  instruction=args.instruction)
        print(f"wrote {out}: {counts}")
        return 0
    raise AssertionError(args.cmd)
