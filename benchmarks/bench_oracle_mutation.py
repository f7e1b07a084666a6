"""The oracle's mutation catch rate on a materialized sim source's real drafts.

Every draft of ``drafts/<source>.parquet`` (and ``<source>.members.parquet``) that the sim
oracle approves as written is mutated one factor word at a time (left/right, red/blue,
clockwise/counterclockwise, up/down, forward/backward) in one step; each mutant is judged
with the draft's slots and without them (text and time span only). Prints the share caught
and the misses.

    .venv/bin/python benchmarks/bench_oracle_mutation.py --config CFG --source sim
"""

from __future__ import annotations

import argparse
import json
import re
import sys

import polars as pl

from finevla_pipeline.config import load_config
from finevla_pipeline.review import oracle
from finevla_pipeline.review.gate import member_drafts_path
from finevla_pipeline.review.pipeline import dataset_dir
from finevla_pipeline.storage import DataRoot

FLIPS = {"left": "right", "right": "left", "red": "blue", "blue": "red",
         "clockwise": "counterclockwise", "counterclockwise": "clockwise", "up": "down",
         "down": "up", "forward": "backward", "backward": "forward"}
_WORD = re.compile(r"\b(" + "|".join(FLIPS) + r")\b", re.IGNORECASE)


def mutants(steps: dict[str, str]):
    for key, text in steps.items():
        for m in _WORD.finditer(text):
            w = m.group(1)
            new = FLIPS[w.lower()]
            new = new.capitalize() if w[0].isupper() else new
            yield key, {**steps, key: text[:m.start()] + new + text[m.end():]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--source", default="sim")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    src, root = cfg.source(a.source), DataRoot(cfg.root)
    gt = oracle.GroundTruth.load(dataset_dir(cfg, src))
    paths = [p for p in (root.drafts(src.name), member_drafts_path(root, src.name))
             if p.is_file()]
    drafts = pl.concat([pl.read_parquet(p).select("episode_index", "steps_json", "slots_json",
                                                  "status") for p in paths])
    n_drafts, approved = 0, 0
    res = {"with_slots": [0, 0], "text_and_span": [0, 0]}
    missed: list[str] = []
    for r in drafts.filter(pl.col("status") == "ok").iter_rows(named=True):
        truth = gt.truth(int(r["episode_index"]))
        if truth is None:
            continue
        n_drafts += 1
        steps, slots = json.loads(r["steps_json"]), json.loads(r["slots_json"] or "{}")
        if oracle.judge(steps, slots, truth).failed:
            continue
        approved += 1
        spans = {k: {"_span_s": v["_span_s"]} for k, v in slots.items() if "_span_s" in v}
        for mode, sl in (("with_slots", slots), ("text_and_span", spans)):
            for key, mut in mutants(steps):
                res[mode][1] += 1
                if oracle.judge(mut, sl, truth).failed:
                    res[mode][0] += 1
                elif len(missed) < 30:
                    missed.append(f"{mode} ep {r['episode_index']} {key}: {mut[key]}")
    print(f"{src.name}: {approved} of {n_drafts} drafts approved as written")
    for mode, (c, n) in res.items():
        print(f"  {mode}: {c}/{n} flips caught ({c / n:.3f})" if n else f"  {mode}: no flips")
    for m in missed:
        print("  missed:", m)
    return 0


if __name__ == "__main__":
    sys.exit(main())
