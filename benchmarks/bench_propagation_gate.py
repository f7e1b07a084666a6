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

``--suite`` instead measures the real thing on a **generated suite**: per seed, a small
state-only ``sim`` (five tasks) and ``sim_bimanual`` (Arm) source, retries included, run
through the real per-source stages in process (``dg.materialize`` of the main job's assets
but the export: generation, canonical, DTW, clusters, representatives, signal drafts,
review queue with the sim oracle, verified with the facts gate). Reported per seed and
source: propagated labels, how many contradict the member's ground truth, how many went
to a member of another variant or retry, coverage, and representatives approved as written
(``label_facts.propagation_outcome``):

    .venv/bin/python benchmarks/bench_propagation_gate.py --suite 10 --work /tmp/x/suite \\
        [--episodes-per-variant 4] [--retry-rate 0.25] [--json out.json]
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


# --------------------------------------------------------------------------- generated suite
SUITE_SOURCES = {
    "sim": ("maniskill_panda_eef", ["FineVLA-Color-v1", "FineVLA-Approach-v1",
                                    "FineVLA-Rotate-v1", "FineVLA-Stack-v1", "FineVLA-Pose-v1"]),
    "sim_bimanual": ("maniskill_two_panda_eef", ["FineVLA-Arm-v1"]),
}
SUITE_ASSETS = ("raw_episodes", "canonical_episodes", "dtw_distances", "trajectory_clusters",
                "representatives", "annotation_drafts", "review_queue", "verified_annotations")


def suite_config(work: Path, seed: int, per_variant: int, retry_rate: float) -> Path:
    """One seed's finevla.yaml: both sim sources, state only (no cameras), retries on."""
    import yaml

    d = work / f"seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    sources = [{"name": n, "format": "maniskill", "preset": preset,
                "sim": {"tasks": tasks, "episodes_per_variant": per_variant, "seed": seed,
                        "cameras": [], "options": {"retry_rate": retry_rate}}}
               for n, (preset, tasks) in SUITE_SOURCES.items()]
    path = d / "finevla.yaml"
    path.write_text(yaml.safe_dump({"data_root": str(d / "data"), "sources": sources}))
    return path


def run_stages(cfg_path: Path, source: str) -> float:
    """The main job's stages but the export, in process, for one source partition."""
    import time

    import dagster as dg

    from finevla_pipeline.assets.common import FineVLAResource
    from finevla_pipeline.definitions import defs

    t0 = time.perf_counter()
    res = dg.materialize(list(defs.assets), selection=dg.AssetSelection.assets(*SUITE_ASSETS),
                         partition_key=source, instance=dg.DagsterInstance.ephemeral(),
                         resources={"finevla": FineVLAResource(config_path=str(cfg_path))},
                         raise_on_error=True)
    if not res.success:
        raise RuntimeError(f"{cfg_path}: the stages of {source!r} failed")
    return time.perf_counter() - t0


def suite_seed(cfg_path: Path, source: str, run: bool = True) -> dict:
    """One seed's source: the stages (unless ``run`` is False: outputs already there), then
    what they did against the ground truth, and what distance alone would have spread."""
    from finevla_pipeline.review.label_facts import propagation_outcome
    from finevla_pipeline.storage import DataRoot

    seconds = run_stages(cfg_path, source) if run else None
    cfg = load_config(cfg_path)
    src, root = cfg.source(source), DataRoot(cfg.root)
    truths = load_ground_truth(dataset_dir(cfg, src))
    verified = pl.read_parquet(root.verified(source)).to_dicts()
    clusters = pl.read_parquet(root.clusters(source))
    out = propagation_outcome(verified, clusters.to_dicts(), truths)
    reps = set(clusters.filter(pl.col("is_representative"))["episode_id"].to_list())
    rows = [r for r in verified if r["provenance"] == "verified" and r["episode_id"] in reps]
    dist = propagate(rows, clusters, reps, src.propagate_max_distance,
                     lambda r, m: GateResult(True, "distance only"))
    _, bad = label_accuracy(dist.rows, truths)
    return {"source": source, "seconds": None if seconds is None else round(seconds, 1),
            **out, "distance_only_propagated": len(dist.rows),
            "distance_only_contradicting": len(bad)}


SUM_KEYS = ("episodes", "clusters", "representatives", "members", "propagated",
            "contradicting", "other_variant_or_retry", "reps_reviewed",
            "reps_approved_as_written", "members_reviewed", "members_approved_as_written",
            "distance_only_propagated", "distance_only_contradicting")


def suite_line(r: dict) -> str:
    return (f"{r.get('seed', 'total')!s:>5} {r['source']:<13} {r['episodes']:>4} ep "
            f"{r['clusters']:>3} cl {r['members']:>4} mem | propagated {r['propagated']:>4}, "
            f"contradicting {r['contradicting']}, other variant/retry "
            f"{r['other_variant_or_retry']}, coverage {r['coverage']} | reps approved as "
            f"written {r['reps_approved_as_written']}/{r['reps_reviewed']}, members "
            f"{r['members_approved_as_written']}/{r['members_reviewed']} | distance only: "
            f"{r.get('distance_only_contradicting', '?')}/"
            f"{r.get('distance_only_propagated', '?')} wrong")


def suite_totals(rows: list[dict]) -> list[dict]:
    """Per source and over all: the sums, coverage recomputed from them (printed)."""
    totals = []
    for source in [*SUITE_SOURCES, None]:
        sel = [r for r in rows if source is None or r["source"] == source]
        t = {k: sum(r.get(k, 0) for r in sel) for k in SUM_KEYS}
        t["coverage"] = round(t["propagated"] / t["members"], 3) if t["members"] else None
        totals.append({"source": source or "all", "seeds": len({r["seed"] for r in sel}), **t})
        print(suite_line(totals[-1]))
    return totals


def run_suite(seeds: range, work: Path, per_variant: int, retry_rate: float,
              json_path: Path | None, run: bool = True) -> int:
    import os

    work = work.resolve()
    first = suite_config(work, seeds[0], per_variant, retry_rate)
    os.environ.setdefault("FINEVLA_CONFIG", str(first))  # the partitions: both sources
    rows: list[dict] = []
    meta = {"per_variant": per_variant, "retry_rate": retry_rate}
    for seed in seeds:
        cfg_path = suite_config(work, seed, per_variant, retry_rate)
        for source in SUITE_SOURCES:
            rows.append({"seed": seed, **suite_seed(cfg_path, source, run)})
            print(suite_line(rows[-1]), flush=True)
            if json_path:
                json_path.write_text(json.dumps({**meta, "rows": rows}, indent=1))
    totals = suite_totals(rows)
    if json_path:
        json_path.write_text(json.dumps({**meta, "rows": rows, "totals": totals}, indent=1))
    return 1 if totals[-1]["contradicting"] else 0


def merge_suites(paths: list[Path]) -> int:
    """The per-seed table and totals of several suite runs' JSON (e.g. seed ranges run side
    by side)."""
    rows = sorted((r for p in paths for r in json.loads(p.read_text())["rows"]),
                  key=lambda r: (r["seed"], r["source"]))
    for r in rows:
        print(suite_line(r))
    return 1 if suite_totals(rows)[-1]["contradicting"] else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", help="random-clusterings mode: a materialized sim source")
    ap.add_argument("--source", default="sim")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--suite", type=int, metavar="N",
                    help="generated-suite mode: N seeds (from --first-seed) through the "
                         "real stages")
    ap.add_argument("--first-seed", type=int, default=0, help="suite mode: seeds start here")
    ap.add_argument("--work", type=Path, help="suite mode: scratch root (one dir per seed)")
    ap.add_argument("--merge", type=Path, nargs="+", help="print the table of suite JSONs")
    ap.add_argument("--report-only", action="store_true",
                    help="suite mode: recount the outputs already under --work, run nothing")
    ap.add_argument("--episodes-per-variant", type=int, default=4)
    ap.add_argument("--retry-rate", type=float, default=0.25)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.merge:
        return merge_suites(a.merge)
    if a.suite:
        if a.work is None:
            ap.error("--suite needs --work")
        return run_suite(range(a.first_seed, a.first_seed + a.suite), a.work,
                         a.episodes_per_variant, a.retry_rate, a.json, not a.report_only)
    if not a.config:
        ap.error("--config is required (or --suite N --work DIR)")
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
