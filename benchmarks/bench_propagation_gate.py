"""Propagation must be right whatever the clusters are: wrong labels spread, gate vs none.

On a materialized sim source (canonical frames + ``ground_truth.parquet``), for each seed
each task's episodes are cut into random clusters (variants and retries mixed on
purpose, one to three representatives each). Every representative gets a *correct* verified label: the sim
oracle's own rendering of its ground-truth steps (what the oracle writes when it corrects).
Then every member within reach receives a label either by distance only (the old rule:
every member) or through the facts gate (``review.gate.SignalGate``: the member's signal
facts vs the representative's and vs the label's words). Reported per seed and in total:
propagated labels, how many contradict the member's ground truth (named factors vs the
variant, ``label_facts.label_accuracy``) and coverage (members labelled / members).

    .venv/bin/python benchmarks/bench_propagation_gate.py --config /tmp/x/finevla.yaml \\
        --source sim --seeds 10 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import polars as pl

from finevla_pipeline.config import load_config
from finevla_pipeline.review import oracle
from finevla_pipeline.review.gate import source_gate
from finevla_pipeline.review.label_facts import label_accuracy
from finevla_pipeline.review.pipeline import dataset_dir
from finevla_pipeline.review.propagate import GateResult, propagate
from finevla_pipeline.storage import episode_id
from finevla_policy.sim.recording import load_ground_truth


def rep_label(rec) -> str:
    t = oracle.truth_of(rec)
    return json.dumps({f"Step{k + 1}": oracle.render_gt_step(g, t)
                       for k, g in enumerate(t.steps)})


def random_clusters(by_task: dict[str, list[str]], rng: np.random.Generator) -> pl.DataFrame:
    """Random clusters inside each task (dedupe clusters per task too), 1-3 reps each."""
    rows: list[dict] = []
    for task, eids in sorted(by_task.items()):
        k = int(rng.integers(1, max(2, len(eids) // 4) + 1))
        assign = rng.integers(0, k, len(eids))
        for c in range(k):
            members = [e for e, a in zip(eids, assign, strict=True) if a == c]
            if members:
                rows += _cluster_rows(f"{task}/{c}", members, rng)
    return pl.DataFrame(rows)


def _cluster_rows(cluster: str, members: list[str], rng: np.random.Generator) -> list[dict]:
    reps = list(rng.choice(members, size=min(len(members), int(rng.integers(1, 4))),
                           replace=False))
    rows = []
    for e in members:
        d = [0.0 if e == r else float(rng.uniform(0.1, 1.0)) for r in reps]
        rows.append({"episode_id": e, "cluster": cluster, "is_representative": e in reps,
                     "rep_episode_ids": reps, "rep_distances": d, "dist_to_rep": min(d)})
    return rows


def run_seed(seed: int, truths, source: str, gate) -> dict:
    rng = np.random.default_rng(seed)
    by_task: dict[str, list[str]] = {}
    for i in sorted(truths):
        by_task.setdefault(str(truths[i].task), []).append(episode_id(source, i))
    clusters = random_clusters(by_task, rng)
    reps = clusters.filter(pl.col("is_representative"))["episode_id"].to_list()
    rows = [{"episode_id": e, "episode_index": int(e.rsplit("/", 1)[1]), "task": "",
             "provenance": "verified", "steps_json": rep_label(truths[int(e.rsplit("/", 1)[1])])}
            for e in reps]
    members = clusters.height - len(reps)
    out = {"seed": seed, "clusters": clusters["cluster"].n_unique(), "members": members}
    for name, g in (("distance_only", lambda r, m: GateResult(True, "distance only")),
                    ("facts_gate", gate)):
        prop = propagate(rows, clusters, set(reps), None, g)
        _, bad = label_accuracy(prop.rows, truths)
        out[name] = {"propagated": len(prop.rows), "contradicting": len(bad),
                     "coverage": round(len(prop.rows) / members, 3) if members else None,
                     "examples": bad[:3]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--source", default="sim")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    src = cfg.source(a.source)
    ddir = dataset_dir(cfg, src)
    truths = load_ground_truth(ddir)
    gate = source_gate(cfg, src, ddir)
    gate.prefetch({episode_id(src.name, i) for i in truths})
    res = [run_seed(s, truths, src.name, gate) for s in range(a.seeds)]
    total = {n: {k: sum(r[n][k] for r in res) for k in ("propagated", "contradicting")}
             for n in ("distance_only", "facts_gate")}
    n_members = sum(r["members"] for r in res)
    for t in total.values():
        t["coverage"] = round(t["propagated"] / n_members, 3) if n_members else None
    for r in res:
        print(f"seed {r['seed']}: {r['clusters']} clusters, {r['members']} members | "
              f"distance only {r['distance_only']['contradicting']}/"
              f"{r['distance_only']['propagated']} wrong | facts gate "
              f"{r['facts_gate']['contradicting']}/{r['facts_gate']['propagated']} wrong "
              f"(coverage {r['facts_gate']['coverage']})")
    print("total:", json.dumps(total))
    if a.json:
        a.json.write_text(json.dumps({"source": src.name, "seeds": res, "total": total},
                                     indent=1))
    return 1 if total["facts_gate"]["contradicting"] else 0


if __name__ == "__main__":
    sys.exit(main())
