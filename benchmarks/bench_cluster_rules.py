"""Cut rules side by side: the paper's single largest-relative-gap cut vs the nested cut.

Planted grasp strategies (tests/dedupe/dedupe_synth.py: top grasp, side grasp, 45 deg wrist
yaw, and a failed-grasp retry; 10 demos each, object position, heights, yaw slop and speed
varied per demo) over ``--seeds`` seeds, with and without exact duplicates, and optionally a
generated sim source's DTW matrices against its ground truth (variant x retry):

    .venv/bin/python benchmarks/bench_cluster_rules.py [--seeds 20] [--data-root DIR [--source sim]]

Prints the adjusted Rand index (mean and minimum over seeds) and k per rule. Not a timed
test: it reports what each rule recovers on the same matrices.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sklearn.metrics import adjusted_rand_score

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "dedupe")]

from dedupe_synth import EEF_FIELD_MAP, planted_grasps

from finevla_pipeline.config import DTWSpec
from finevla_pipeline.dedupe.cluster import ClusterSpec, cluster_matrix
from finevla_pipeline.dedupe.pipeline import compute_task_matrices

RULES = {"paper": ClusterSpec(cut="paper"), "nested": ClusterSpec()}


def planted_rows(seeds: int) -> list[dict]:
    rows = []
    for kinds in (("top", "side", "yaw"), ("top", "side", "yaw", "retry")):
        for dup in (0, 3):
            for seed in range(seeds):
                fr, ep, truth = planted_grasps(per=10, kinds=kinds, seed=seed, duplicates=dup)
                M = compute_task_matrices(fr, ep, EEF_FIELD_MAP, DTWSpec())[0].distances
                for name, spec in RULES.items():
                    cl = cluster_matrix(M, spec)
                    rows.append({"set": f"{len(kinds)} strategies, {dup} duplicates",
                                 "rule": name, "k": cl.k,
                                 "ari": adjusted_rand_score(truth, cl.labels)})
    return rows


def sim_rows(data_root: Path, source: str) -> list[dict]:
    from finevla_pipeline.dedupe.pipeline import read_matrices
    from finevla_policy.sim.recording import read_ground_truth
    gt = read_ground_truth(data_root / "raw" / source / "dataset")
    truth = {int(r["episode_index"]): f"{r['variant']}|{r['retry']}"
             for r in gt.iter_rows(named=True)}
    rows = []
    for tm in read_matrices(data_root / "dtw" / source):
        y = [truth[int(e.rpartition("/")[2])] for e in tm.episode_ids]
        for name, spec in RULES.items():
            cl = cluster_matrix(tm.distances, spec)
            rows.append({"set": f"{source} {tm.task_id}", "rule": name, "k": cl.k,
                         "true_k": len(set(y)), "ari": adjusted_rand_score(y, cl.labels)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--data-root", type=Path)
    ap.add_argument("--source", action="append", help="sim source(s) under --data-root "
                    "(default: sim and sim_bimanual where present)")
    a = ap.parse_args()
    import polars as pl
    rows = planted_rows(a.seeds)
    if a.data_root:
        for src in a.source or ["sim", "sim_bimanual"]:
            if (a.data_root / "dtw" / src).is_dir():
                rows += sim_rows(a.data_root, src)
    df = pl.DataFrame(rows, infer_schema_length=None)
    agg = [pl.col("ari").mean().round(3).alias("ari_mean"), pl.col("ari").min().round(3)
           .alias("ari_min"), pl.col("k").min().alias("k_min"), pl.col("k").max().alias("k_max")]
    if "true_k" in df.columns:
        agg.append(pl.col("true_k").max())
    out = df.group_by("set", "rule", maintain_order=True).agg(agg)
    with pl.Config(tbl_rows=100, tbl_width_chars=140):
        print(out)


if __name__ == "__main__":
    main()
