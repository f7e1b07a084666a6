"""``finevla config check|show``: validate the pipeline config and print what it resolves to.

``check`` goes further than loading: every source's path must exist, and each LeRobot
source's field map is checked against its own ``meta/info.json`` (every slice's key is a
feature of the dataset, and no slice reaches past that feature's width). Each problem is
one line naming the config file, the source and the field; the exit status is 1 if any.
A source with a bad entry (a preset typo) is reported without hiding the others.
"""

from __future__ import annotations

import argparse
import json
import math

from finevla_pipeline.config import Config, ConfigError, FieldMap, SourceConfig, load_config

DEFAULT_KEYS = {"state": "observation.state", "action": "action"}


def _slice_problems(fm: FieldMap, features: dict, info_path: str, where: str) -> list[str]:
    out = []
    for i, sl in enumerate(fm.slices):
        for role in ("state", "action"):
            ref = getattr(sl, role)
            if ref is None:
                continue
            key = ref.key or DEFAULT_KEYS[role]
            field = f"{where}: field_map.slices[{i}] ({sl.name!r}).{role}"
            feat = features.get(key)
            if not isinstance(feat, dict):
                out.append(f"{field}: key {key!r} is not a feature of {info_path} "
                           f"(it has {sorted(features)[:12]})")
                continue
            width = math.prod(int(n) for n in feat.get("shape") or [1])
            if ref.stop > width:
                out.append(f"{field}: [{ref.start}:{ref.stop}] is wider than {key!r}, which "
                           f"has {width} values in {info_path}")
    return out


def source_problems(cfg: Config, src: SourceConfig) -> list[str]:
    """What is wrong with one (validly written) source against the files it names."""
    from finevla_pipeline.sources.lerobot import SourceError, read_info

    where = f"{cfg.config_path}: source {src.name!r}"
    path = cfg.source_path(src)
    if path is None:
        return []
    if not path.exists():
        return [f"{where}: path: {path} does not exist"]
    if src.format != "lerobot":
        return []
    try:
        info = read_info(path)
    except SourceError as err:
        return [f"{where}: path: {err}"]
    features = info.get("features") if isinstance(info.get("features"), dict) else {}
    return _slice_problems(cfg.field_map(src), features, str(path / "meta" / "info.json"),
                           where)


def check(cfg: Config) -> int:
    problems = [msg for msg in cfg.invalid_sources.values()]
    print(f"{cfg.config_path}: data root {cfg.root}")
    for s in cfg.sources:
        mine = source_problems(cfg, s)
        problems += mine
        fm = cfg.field_map(s)
        status = "ok" if not mine else f"{len(mine)} problem(s)"
        print(f"  {s.name:<14} {s.format:<9} {len(fm.slices)} slices, arms {fm.arms}: {status}")
    for name in cfg.invalid_sources:
        print(f"  {name:<14} invalid entry")
    if problems:
        print("problems:\n" + "\n".join(problems))
        return 1
    print("ok")
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="finevla config")
    sub = ap.add_subparsers(dest="cmd", required=True)
    check_help = ("validate the config, every preset it names and every source against "
                  "its dataset's info.json")
    for name, help_ in (("check", check_help),
                        ("show", "print the resolved config with field maps as JSON")):
        p = sub.add_parser(name, help=help_)
        p.add_argument("--config", default=None, help="config file (default: $FINEVLA_CONFIG "
                       "or finevla.yaml)")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, strict=args.cmd == "show")
    except ConfigError as err:
        print(f"config error:\n{err}")
        return 1
    if args.cmd == "check":
        return check(cfg)
    out = cfg.model_dump(mode="json")
    for s, raw in zip(cfg.sources, out["sources"], strict=True):
        raw["field_map"] = cfg.field_map(s).model_dump(mode="json")
    print(json.dumps(out, indent=2))
    return 0
