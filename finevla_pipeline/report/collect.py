"""Read every materialized table under a data root into plain, JSON-able report data.

Each section is optional: a stage that was never materialized gives ``None`` (the report
says so) instead of failing the whole report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from finevla_pipeline.mixtures.ratios import RATIO_KEYS

VERDICT_PREFIX = "verdict_"


def _read(path: Path) -> pl.DataFrame | None:
    return pl.read_parquet(path) if path.is_file() else None


def _counts(df: pl.DataFrame | None, col: str) -> dict[str, int]:
    if df is None or col not in df.columns or df.height == 0:
        return {}
    return {str(k): int(v) for k, v in df.group_by(col).len().sort(col).iter_rows()}


def _words(text: str | None) -> int:
    return len(str(text or "").split())


def _fg_words(verified: pl.DataFrame) -> list[int]:
    out = []
    for s in verified["steps_json"].to_list():
        try:
            steps = json.loads(s or "{}")
        except json.JSONDecodeError:
            continue
        out.append(sum(_words(v) for v in steps.values()))
    return out


def source_data(root: Path, source: str) -> dict[str, Any]:
    """Data section of one source: episodes in / kept / rejected by reason, clusters,
    representatives, words per instruction raw -> FG, verdicts, propagated labels."""
    index = _read(root / "raw" / source / "index.parquet")
    # input episodes an MCAP/HDF5 conversion rejected (raw_episodes; not in the index)
    raw_rej = _read(root / "raw" / source / "rejected.parquet")
    n_raw_rej = 0 if raw_rej is None else raw_rej.height
    canon = _read(root / "canonical" / source / "episodes.parquet")
    clusters = _read(root / "clusters" / f"{source}.parquet")
    verified = _read(root / "verified" / f"{source}.parquet")
    out: dict[str, Any] = {"source": source,
                           "episodes_in": None if index is None else index.height + n_raw_rej}
    if canon is not None:
        rej = canon.filter(~pl.col("kept"))
        if n_raw_rej:
            rej = pl.concat([rej.select("reason_code"), raw_rej.select("reason_code")])
        out |= {"kept": int(canon["kept"].sum()), "rejected": rej.height,
                "rejected_by_reason": _counts(rej, "reason_code")}
    if clusters is not None:
        out |= {"clusters": int(clusters["cluster"].n_unique()),
                "representatives": int(clusters["is_representative"].sum())}
    if index is not None:
        raw_w = [_words(t) for t in index["raw_instruction"].to_list()]
        out["raw_words_mean"] = float(np.mean(raw_w)) if raw_w else None
    if verified is not None and verified.height:
        fg = _fg_words(verified)
        out |= {"fg_words_mean": float(np.mean(fg)) if fg else None,
                "verified": verified.height,
                "provenance": _counts(verified, "provenance"),
                "decisions": _counts(verified, "decision"),
                "verdicts": {c.removeprefix(VERDICT_PREFIX): _counts(verified, c)
                             for c in verified.columns if c.startswith(VERDICT_PREFIX)}}
    return out


def dedupe_data(root: Path, source: str, top: int = 2) -> list[dict[str, Any]]:
    """The ``top`` largest tasks' DTW matrices with their episodes' clusters."""
    idx = _read(root / "dtw" / source / "index.parquet")
    clusters = _read(root / "clusters" / f"{source}.parquet")
    if idx is None:
        return []
    out = []
    for row in idx.sort("n_episodes", descending=True).head(top).iter_rows(named=True):
        path = root / "dtw" / source / row["file"]
        if not path.is_file():
            continue
        z = np.load(path, allow_pickle=False)
        ids = [str(x) for x in z["episode_ids"]]
        lab, rep = {}, {}
        if clusters is not None:
            lab = dict(clusters.select("episode_id", "cluster_index").iter_rows())
            rep = dict(clusters.select("episode_id", "is_representative").iter_rows())
        out.append({"source": source, "task": row["task"], "task_id": row["task_id"],
                    "episode_ids": ids, "distances": z["distances"].tolist(),
                    "clusters": [int(lab.get(i, -1)) for i in ids],
                    "representative": [bool(rep.get(i, False)) for i in ids]})
    return out


def mixtures_data(root: Path) -> list[dict[str, Any]]:
    out = []
    for key in RATIO_KEYS:
        p = root / "mixtures" / key / "stats.json"
        if p.is_file():
            s = json.loads(p.read_text())
            out.append({"ratio": key, "rows": s.get("rows"), "episodes": s.get("episodes"),
                        "fg_fraction": s.get("fg_fraction"),
                        "observed_fg_fraction": (s.get("check") or {}).get(
                            "observed_fg_fraction"),
                        "excluded": s.get("excluded", {})})
    return out


def eval_data(root: Path) -> list[dict[str, Any]]:
    """Every ``eval/<ratio>/<head>/summary.json`` in ratio order, each with its training-run
    ``replicates`` (the primary first, then ``eval/<ratio>/seeds/<k>/<head>/`` by seed)."""
    from finevla_pipeline.train_data import trainer_seed

    out = []
    base = root / "eval"
    for key in RATIO_KEYS:
        d = base / key
        if not d.is_dir():
            continue
        for head_dir in sorted(p for p in d.iterdir()
                               if not p.name.startswith(".") and (p / "summary.json").is_file()):
            head = head_dir.name
            runs = [_run(head_dir, trainer_seed(root / "policies" / key / head))]
            seeds = sorted((p for p in (d / "seeds").glob(f"*/{head}")
                            if p.parent.name.isdigit() and (p / "summary.json").is_file()),
                           key=lambda p: int(p.parent.name))
            runs += [_run(p, int(p.parent.name)) for p in seeds]
            out.append({"ratio": key, "head": head, "dir": str(head_dir),
                        "summary": runs[0]["summary"], "trials": runs[0]["trials"],
                        "replicates": runs})
    return out


def _run(eval_dir: Path, seed: int | None) -> dict[str, Any]:
    trials = eval_dir / "trials.parquet"
    s = json.loads((eval_dir / "summary.json").read_text())
    return {"seed": seed, "dir": str(eval_dir), "summary": with_decided(s, trials),
            "trials": str(trials) if trials.is_file() else None}


DECIDED_KEYS = ("S_decided_mean", "S_decided_mean_ci")


def with_decided(summary: dict[str, Any], trials: Path) -> dict[str, Any]:
    """A summary written before S among decided trials had an interval gets it from its
    ``trials.parquet`` (read only; recomputed with the same statistics, the group's
    ``S_decided_from`` says so). Anything else in the summary is left as written."""
    groups = summary.get("groups", [])
    if all("S_decided_mean_ci" in g for g in groups):
        return summary
    if not trials.is_file():
        return summary
    from finevla_policy.eval.stats import summarize

    fresh = {(g["mode"], g["guidance"]): g for g in summarize(pl.read_parquet(trials))["groups"]}
    for g in groups:
        f = fresh.get((g["mode"], g["guidance"]))
        if f is None or "S_decided_mean_ci" in g:
            continue
        g.update({k: f[k] for k in DECIDED_KEYS}, S_decided_from="trials.parquet")
        for name, fac in g.get("factors", {}).items():
            fac["S_decided"] = f["factors"].get(name, {}).get("S_decided")
        by = {r["task_name"]: r for r in f["tasks"]}
        for r in g.get("tasks", []):
            if "steerability_decided" in by.get(r["task_name"], {}):
                r["steerability_decided"] = by[r["task_name"]]["steerability_decided"]
    return summary


def bench_data(root: Path) -> list[dict[str, Any]] | None:
    scores = _read(root / "bench" / "scores.parquet")
    if scores is None:
        return None
    return scores.fill_null("").to_dicts()


def experiment_data(root: Path) -> dict[str, Any] | None:
    p = root / "experiment.json"
    return json.loads(p.read_text()) if p.is_file() else None


def collect(root: str | Path, sources: list[str],
            timings: dict[str, dict[str, float]] | None = None) -> dict[str, Any]:
    root = Path(root)
    return {"data_root": str(root),
            "data": [source_data(root, s) for s in sources],
            "dedupe": [d for s in sources for d in dedupe_data(root, s)],
            "mixtures": mixtures_data(root), "evaluations": eval_data(root),
            "bench": bench_data(root), "experiment": experiment_data(root),
            "timings": timings or {}}
