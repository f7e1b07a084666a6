"""``finevla annotate ...``: draft annotations outside Dagster, inspect prompts and frames.

    finevla annotate drafts --source sim [--mode kinematic|vlm|hybrid] [--out PATH]
    finevla annotate episode --source sim --episode 3 [--mode ...]
    finevla annotate prompt fg_single_view [--task "..."]
    finevla annotate sheet --dataset DIR --episode 0 --out sheet.jpg [--camera KEY]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from finevla_pipeline.config import ConfigError, load_config
from finevla_pipeline.storage import DataRoot, episode_id, write_parquet


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="finevla annotate", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="config file (default: $FINEVLA_CONFIG)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("drafts", help="write drafts/<source>.parquet for the representatives")
    d.add_argument("--source", required=True)
    d.add_argument("--mode", choices=("kinematic", "vlm", "hybrid"), default=None)
    d.add_argument("--out", type=Path, default=None)
    e = sub.add_parser("episode", help="print one representative's draft as JSON")
    e.add_argument("--source", required=True)
    e.add_argument("--episode", type=int, required=True)
    e.add_argument("--mode", choices=("kinematic", "vlm", "hybrid"), default="kinematic")
    p = sub.add_parser("prompt", help="print a rendered prompt file")
    p.add_argument("name")
    p.add_argument("--task", default="Pick up the cube.")
    s = sub.add_parser("sheet", help="write a timestamped contact sheet of one episode")
    s.add_argument("--dataset", type=Path, required=True)
    s.add_argument("--episode", type=int, required=True)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--camera", default=None)
    return ap


def _drafts(args) -> int:
    from finevla_pipeline.annotate.pipeline import build_drafts

    cfg = load_config(args.config)
    src = cfg.source(args.source)
    df, summary = build_drafts(cfg, src, args.mode)
    out = args.out or DataRoot(cfg.root).drafts(src.name)
    write_parquet(df, out)
    print(json.dumps({"path": str(out), **summary}, indent=2))
    return 0 if summary["failed"] == 0 else 1


def _episode(args) -> int:
    import polars as pl

    from finevla_pipeline.annotate.drafts import draft_episode, jobs_from_tables
    from finevla_pipeline.annotate.pipeline import load_inputs, make_context, privileged_objects

    cfg = load_config(args.config)
    src, root = cfg.source(args.source), DataRoot(cfg.root)
    reps, frames = load_inputs(root, src.name)
    eid = episode_id(src.name, args.episode)
    reps = reps.filter(pl.col("episode_id") == eid)
    if reps.height == 0:
        print(f"{eid}: not a representative of {root.reps(src.name)}", file=sys.stderr)
        return 2
    jobs = jobs_from_tables(reps, frames, privileged_objects(root.raw_dataset_dir(src.name),
                                                            src.name))
    ctx, _ = make_context(cfg, src, root, args.mode)
    row = draft_episode(jobs[0], ctx)
    for k in ("steps_json", "slots_json"):
        row[k] = json.loads(row[k]) if row[k] else None
    print(json.dumps(row, indent=2))
    return 0 if row["status"] == "ok" else 1


def _prompt(args) -> int:
    from finevla_pipeline.annotate.prompts import load_prompt

    t = load_prompt(args.name)
    values = {"task": args.task, "n_frames": 40, "fps": 4.0, "duration_s": "10.0", "n_views": 3,
                  "views": "MAIN view (front); WRIST view (left_wrist); WRIST view (right_wrist)",
                  "n_steps": 3, "skeleton": "Step1: 0.00s-1.00s; primitive=approach",
                  "previous": "(previous answer)", "error": "(error)", "count_rule": ""}
    system, user = t.render(**values)
    print(f"# {t.tag}\n\n[system]\n{system}\n\n[user]\n{user}")
    return 0


def _sheet(args) -> int:
    from finevla_pipeline.annotate.frames import EpisodeVideos, contact_sheets, load_frames, to_jpeg
    from finevla_pipeline.storage import write_bytes

    videos = EpisodeVideos(args.dataset)
    n = _episode_length(args.dataset, args.episode)
    keys = [args.camera] if args.camera else None
    fs = load_frames(videos, f"x/{args.episode}", args.episode, n, keys=keys)
    sheets = contact_sheets(fs.main)
    for i, sh in enumerate(sheets):
        out = args.out if len(sheets) == 1 else args.out.with_stem(f"{args.out.stem}_{i}")
        write_bytes(to_jpeg(sh.image), out)
        print(f"{out}: {sh.n_tiles} tiles {sh.t0:.2f}s-{sh.t1:.2f}s")
    return 0


def _episode_length(dataset: Path, episode: int) -> int:
    import polars as pl

    jl = dataset / "meta" / "episodes.jsonl"
    if jl.is_file():
        for line in jl.read_text().splitlines():
            d = json.loads(line)
            if int(d["episode_index"]) == episode:
                return int(d["length"])
    files = sorted((dataset / "meta" / "episodes").glob("*/*.parquet"))
    for f in files:
        df = pl.read_parquet(f, columns=["episode_index", "length"])
        hit = df.filter(pl.col("episode_index") == episode)
        if hit.height:
            return int(hit["length"][0])
    raise KeyError(f"{dataset}: episode {episode} not found in its metadata")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return {"drafts": _drafts, "episode": _episode, "prompt": _prompt,
                "sheet": _sheet}[args.cmd](args)
    except (ConfigError, FileNotFoundError, KeyError, ValueError) as err:
        print(f"finevla annotate {args.cmd}: {err}", file=sys.stderr)
        return 2
