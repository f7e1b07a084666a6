"""``finevla report build`` (collect + render under the data root) and ``finevla report
open`` (serve ``report/`` on 127.0.0.1 and print the address)."""

from __future__ import annotations

import argparse
import sys
import webbrowser


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="finevla report", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("build", help="write report/index.html and report/report.json")
    o = sub.add_parser("open", help="serve report/ on 127.0.0.1")
    o.add_argument("--port", type=int, default=8765)
    o.add_argument("--no-browser", action="store_true", help="only print the address")
    return p


def build() -> int:
    from finevla_pipeline.config import load_config
    from finevla_pipeline.report.collect import collect
    from finevla_pipeline.report.render import write_report

    cfg = load_config()
    paths = write_report(collect(cfg.root, [s.name for s in cfg.sources]), cfg.root / "report")
    print(paths["html"])
    return 0


def open_report(port: int, browser: bool) -> int:
    from finevla_pipeline.config import load_config
    from finevla_pipeline.report.serve import make_server

    srv = make_server(load_config().root / "report", port)
    url = f"http://127.0.0.1:{srv.server_address[1]}/index.html"
    print(f"serving the report at {url} (Ctrl-C stops)", flush=True)
    if browser:
        webbrowser.open(url)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.server_close()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.cmd == "build":
        return build()
    return open_report(args.port, not args.no_browser)
