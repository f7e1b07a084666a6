"""``finevla bench``: build the items, answer them with a configured model, score.

    finevla bench build                 # bench/items/{vqa,captions}.jsonl from the data root
    finevla bench predict MODEL [...]   # bench/predictions/<MODEL>/ (a bench.models name)
    finevla bench score [MODEL ...]     # bench/scores.parquet + scores.md (all by default)
"""

from __future__ import annotations

import argparse
import json
import sys

from finevla_pipeline.config import ConfigError, load_config


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", help="config file (default: $FINEVLA_CONFIG or finevla.yaml)")
    p = argparse.ArgumentParser(prog="finevla bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("build", parents=[common],
                   help="write bench/items/ from verified annotations and facts")
    pr = sub.add_parser("predict", parents=[common], help="answer the bench with configured models")
    pr.add_argument("models", nargs="+")
    sc = sub.add_parser("score", parents=[common], help="score the models that have predictions")
    sc.add_argument("models", nargs="*")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from finevla_pipeline.bench import pipeline

    try:
        cfg = load_config(args.config)
        if args.cmd == "build":
            out = pipeline.build_items(cfg)
        elif args.cmd == "predict":
            out = {m: pipeline.run_predictions(cfg, m, progress=True) for m in args.models}
        else:
            out = pipeline.run_scores(cfg, args.models or None)
            print(out.pop("table"))
    except (ConfigError, FileNotFoundError, KeyError, ValueError) as err:
        print(f"finevla bench: {err}", file=sys.stderr)
        return 1
    print(json.dumps(out, indent=2, default=str))
    return 0
