"""``finevla config check|show``: validate the pipeline config and print what it resolves to."""

from __future__ import annotations

import argparse
import json

from finevla_pipeline.config import ConfigError, load_config


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="finevla config")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, help_ in (("check", "validate the config and every preset it names"),
                        ("show", "print the resolved config with field maps as JSON")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--config", default=None, help="config file (default: $FINEVLA_CONFIG "
                       "or finevla.yaml)")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as err:
        print(f"config error:\n{err}")
        return 1
    if args.cmd == "check":
        print(f"{cfg.config_path}: ok; data root {cfg.root}")
        for s in cfg.sources:
            fm = cfg.field_map(s)
            print(f"  {s.name:<14} {s.format:<9} {len(fm.slices)} slices, arms {fm.arms}")
        return 0
    out = cfg.model_dump(mode="json")
    for s, raw in zip(cfg.sources, out["sources"], strict=True):
        raw["field_map"] = cfg.field_map(s).model_dump(mode="json")
    print(json.dumps(out, indent=2))
    return 0
