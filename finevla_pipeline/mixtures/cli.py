"""``finevla mixtures ...``: build, inspect and export the FG:Raw training mixtures.

    finevla mixtures build [--ratio R ...]          # default: every ratio of train.ratios
    finevla mixtures show --ratio R                 # stats.json + the instruction lengths
    finevla mixtures export --ratio R --out DIR [--source S] [--instruction raw|fg|both]
    finevla mixtures bench-split                    # episode ids held out for the benchmark

``--instruction`` is the old ``review export`` vocabulary: ``raw`` = ``--ratio raw_only``,
``fg`` = ``--ratio fg_only``, ``both`` = ``fg_only`` with the task ``"<raw>: <FG>"``.
``--config PATH`` picks the pipeline config (default: $FINEVLA_CONFIG or finevla.yaml).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from finevla_pipeline.config import ConfigError, load_config


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="finevla mixtures", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None, help="pipeline config (default: $FINEVLA_CONFIG)")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="write mixtures/<ratio>/ (manifest, episodes, stats)")
    b.add_argument("--ratio", action="append", help="repeatable; default: train.ratios")
    s = sub.add_parser("show", help="print a mixture's stats.json")
    s.add_argument("--ratio", required=True)
    e = sub.add_parser("export", help="write a mixture as a LeRobot v3.0 dataset")
    g = e.add_mutually_exclusive_group(required=True)
    g.add_argument("--ratio", help="ratio key, e.g. 1:2")
    g.add_argument("--instruction", choices=("raw", "fg", "both"),
                   help="alias: raw = raw_only, fg = fg_only, both = fg_only with "
                        "'<raw>: <FG>' tasks")
    e.add_argument("--out", required=True, help="output directory (replaced atomically)")
    e.add_argument("--source", default=None, help="the source to export (a mixture over "
                                                  "several sources needs one)")
    sub.add_parser("bench-split", help="print the benchmark split's episode ids (JSON)")
    return p


def _build(cfg, ratios: list[str]) -> int:
    from finevla_pipeline.mixtures.build import write_mixture

    failed = 0
    for key in ratios:
        mix, out = write_mixture(cfg, key)
        c = mix.check
        failed += not c.passed
        print(f"{key}: {mix.stats['rows']} rows, {mix.stats['episodes']} episodes -> {out} "
              f"(FG fraction configured {c.configured:.3f}, observed {c.observed:.3f}, "
              f"{'ok' if c.passed else 'CHECK FAILED'})")
    return 1 if failed else 0


def _export(cfg, args: argparse.Namespace) -> int:
    from finevla_pipeline.mixtures.export import INSTRUCTION_ALIASES, export_mixture

    ratio = args.ratio or INSTRUCTION_ALIASES[args.instruction]
    mode = "both" if args.instruction == "both" else "fg"
    summary = export_mixture(cfg.root, ratio, Path(args.out), source=args.source,
                             fg_text_mode=mode)
    print(f"wrote {args.out}: {json.dumps(summary.as_dict(), sort_keys=True)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        cfg = load_config(args.config)
        if args.cmd == "build":
            return _build(cfg, args.ratio or list(cfg.train.ratios))
        if args.cmd == "show":
            from finevla_pipeline.mixtures.build import load_stats

            print(json.dumps(load_stats(cfg.root, args.ratio), indent=2, sort_keys=True))
            return 0
        if args.cmd == "export":
            return _export(cfg, args)
        if args.cmd == "bench-split":
            from finevla_pipeline.mixtures.pool import bench_split

            print(json.dumps(bench_split(cfg), indent=1))
            return 0
    except (ConfigError, FileNotFoundError, ValueError) as err:
        print(f"finevla mixtures: {err}", file=sys.stderr)
        return 2
    raise AssertionError(args.cmd)
