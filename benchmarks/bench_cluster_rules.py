"""Cut rules side by side: the paper's single largest-relative-gap cut, the nested cut, and
either one followed by the split by signal facts.

Planted grasp strategies (tests/dedupe/dedupe_synth.py: top grasp, side grasp, 45 deg wrist
yaw, and a failed-grasp retry; 10 demos each, object position, heights, yaw slop and speed
varied per demo) over ``--seeds`` seeds from ``--first-seed``, with and without exact
duplicates (no facts: the synthetic tables carry no signal annotator input the gate reads),
and optionally a generated sim data root's DTW matrices against its ground truth
(variant x retry), with the members' signal facts read by the propagation gate:

    .venv/bin/python benchmarks/bench_cluster_rules.py [--seeds 20] [--first-seed 0] \\
        [--config FINEVLA_YAML [--source sim --source sim_bimanual]]

Prints the adjusted Rand index (mean and minimum over seeds) and k per rule, and for the
sim the representatives, the members whose signal facts agree with their nearest
representative's (``gate_ok``: the propagation gate's first check) and the variant x retry
combinations with >= 3 members that got no representative. Not a
timed test: it reports what each rule recovers on the same matrices.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "dedupe")]

from dedupe_synth import EEF_FIELD_MAP, planted_grasps

from finevla_pipeline.config import DTWSpec
from finevla_pipeline.dedupe.cluster import ClusterSpec, cluster_matrix
from finevla_pipeline.dedupe.pipeline import FACTOR_NAMES, compute_task_matrices, fact_key
from finevla_pipeline.dedupe.representatives import member_table

RULES = {"paper": ClusterSpec(cut="paper"), "nested": ClusterSpec(),
         "nested (no min height)": ClusterSpec(nested_min_height=0.0)}
# (cut, keys): keys None = DTW only, "facts" = the default key, "zone" = zone for every arm
SIM_RULES = {"paper": (RULES["paper"], None), "nested": (RULES["nested"], None),
             "paper + facts": (RULES["paper"], "facts"),
             "nested + facts": (RULES["nested"], "facts"),
             "nested + facts, no merge": (ClusterSpec(merge_uniform=False), "facts"),
             "nested + facts, zone for every arm": (RULES["nested"], "zone")}


def planted_rows(seeds: int, first: int) -> list[dict]:
    rows = []
    for kinds in (("top", "side", "yaw"), ("top", "side", "yaw", "retry")):
        for dup in (0, 3):
            for seed in range(first, first + seeds):
                fr, ep, truth = planted_grasps(per=10, kinds=kinds, seed=seed, duplicates=dup)
                M = compute_task_matrices(fr, ep, EEF_FIELD_MAP, DTWSpec())[0].distances
                for name, spec in RULES.items():
                    cl = cluster_matrix(M, spec)
                    rows.append({"set": f"{len(kinds)} strategies, {dup} duplicates",
                                 "rule": name, "k": cl.k,
                                 "ari": adjusted_rand_score(truth, cl.labels)})
    return rows


def _reps(tm, cl, y: list[str], facts, diverse: bool) -> tuple[int, list[str], int, int]:
    """Representatives, the variant x retry combinations with >= 3 members and none, and
    (members, members whose signal facts agree with their nearest representative's: the
    propagation gate's first check, so an upper bound of what propagation can label)."""
    from finevla_pipeline.review.label_facts import disagreements
    full = [fact_key(facts(e), FACTOR_NAMES, True) for e in tm.episode_ids] if diverse else None
    df = member_table(tm.task, tm.task_id, list(tm.episode_ids), tm.distances, cl,
                      np.ones(len(y)), rep_keys=full)
    pos = {e: i for i, e in enumerate(tm.episode_ids)}
    reps = df.filter(df["is_representative"])["episode_id"]
    covered = {y[pos[e]] for e in reps}
    members = df.filter(~df["is_representative"])
    agree = sum(not isinstance(facts(m), str) and not isinstance(facts(r), str)
                and not disagreements(facts(m), facts(r))
                for m, r in zip(members["episode_id"], members["nearest_rep_id"], strict=True))
    return (len(reps), sorted(c for c in set(y) if y.count(c) >= 3 and c not in covered),
            members.height, agree)


def gt_retry(row: dict) -> bool:
    """Retry per the ground truth: its ``retry`` label, or a ``retry`` step it recorded (one
    seed-2 demo has a natural failed grasp and re-grasp under ``retry: false``)."""
    return bool(row["retry"]) or "retry" in (row.get("step_names") or [])


def sim_rows(cfg, source: str) -> list[dict]:
    from finevla_pipeline.dedupe.pipeline import read_matrices, source_facts
    from finevla_policy.sim.recording import read_ground_truth
    root = Path(cfg.root)
    gt = read_ground_truth(root / "raw" / source / "dataset")
    truth = {int(r["episode_index"]): f"{r['variant']}|{'retry' if gt_retry(r) else 'once'}"
             for r in gt.iter_rows(named=True)}
    mats = read_matrices(root / "dtw" / source)
    facts = source_facts(cfg, cfg.source(source), {e for m in mats for e in m.episode_ids})
    rows = []
    for tm in mats:
        y = [truth[int(e.rpartition("/")[2])] for e in tm.episode_ids]
        keys = {"facts": [fact_key(facts(e), FACTOR_NAMES) for e in tm.episode_ids],
                "zone": [fact_key(facts(e), FACTOR_NAMES, True) for e in tm.episode_ids]}
        for name, (spec, kk) in SIM_RULES.items():
            cl = cluster_matrix(tm.distances, spec, keys[kk] if kk else None)
            n_reps, missing, n_mem, agree = _reps(tm, cl, y, facts, kk is not None)
            rows.append({"set": f"{source} {tm.task_id}", "rule": name, "k": cl.k,
                         "true_k": len(set(y)), "ari": adjusted_rand_score(y, cl.labels),
                         "reps": n_reps, "members": n_mem, "gate_ok": agree,
                         "uncovered": ", ".join(missing) or "-"})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--config", type=Path, help="a finevla.yaml whose data root holds "
                    "generated sim sources with their dtw/ matrices")
    ap.add_argument("--source", action="append", help="sim source(s) of --config "
                    "(default: sim and sim_bimanual where present)")
    a = ap.parse_args()
    import polars as pl
    rows = planted_rows(a.seeds, a.first_seed) if a.seeds else []
    if a.config:
        from finevla_pipeline.config import load_config
        cfg = load_config(a.config)
        for src in a.source or ["sim", "sim_bimanual"]:
            if (Path(cfg.root) / "dtw" / src).is_dir():
                rows += sim_rows(cfg, src)
    df = pl.DataFrame(rows, infer_schema_length=None)
    agg = [pl.col("ari").mean().round(3).alias("ari_mean"), pl.col("ari").min().round(3)
           .alias("ari_min"), pl.col("k").min().alias("k_min"), pl.col("k").max().alias("k_max")]
    if "true_k" in df.columns:
        agg += [pl.col("true_k").max(), pl.col("reps").sum(), pl.col("members").sum(),
                pl.col("gate_ok").sum(), pl.col("uncovered").first()]
    out = df.group_by("set", "rule", maintain_order=True).agg(agg)
    with pl.Config(tbl_rows=200, tbl_width_chars=200, fmt_str_lengths=60):
        print(out)


if __name__ == "__main__":
    main()
