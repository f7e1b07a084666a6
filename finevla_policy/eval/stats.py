"""Statistics of a trial table: Wilson intervals, steerability S per pair, the per-factor
table (ID average, OOD, all-tasks average) and a paired bootstrap between checkpoints.

Trial tables are the frames of :func:`finevla_policy.eval.runner.trials_frame`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import polars as pl

Z95 = 1.959963984540054
FACTORS = ("colour", "approach", "rotation", "pose", "arm")


@dataclass(frozen=True)
class Rate:
    k: int
    n: int
    rate: float
    lo: float
    hi: float


def wilson(k: int, n: int, z: float = Z95) -> Rate:
    """Wilson score interval of k successes in n trials (n = 0 gives rate NaN, [0, 1])."""
    if n <= 0:
        return Rate(0, 0, float("nan"), 0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # clamp into [0, p] and [p, 1]: at k = 0 (or n) mid - half is a rounding error off p
    return Rate(int(k), int(n), p, min(p, max(0.0, mid - half)), max(p, min(1.0, mid + half)))


def _rate(df: pl.DataFrame, col: str) -> dict:
    k = int(df[col].sum()) if df.height else 0
    return asdict(wilson(k, df.height))


def _mean_ci(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    m = float(np.mean(x))
    half = Z95 * float(np.std(x, ddof=1)) / math.sqrt(len(x)) if len(x) > 1 else float("nan")
    return {"mean": m, "lo": max(0.0, m - half), "hi": min(1.0, m + half), "n": len(x)}


def steerability(df: pl.DataFrame, pair: tuple[str, str], rng: np.random.Generator,
                 n_boot: int = 1000, keep_boot: bool = False) -> dict:
    """S = P(follow A | asked A) + P(follow B | asked B) - 1 over the scenes both variants
    ran in, with a bootstrap 95% interval over those scenes."""
    a, b = (df.filter(pl.col("variant") == v).select("episode", "followed") for v in pair)
    both = a.join(b, on="episode", suffix="_b").sort("episode")
    if both.height == 0:
        return {"S": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0}
    fa = both["followed"].to_numpy().astype(float)
    fb = both["followed_b"].to_numpy().astype(float)
    s = float(fa.mean() + fb.mean() - 1)
    idx = rng.integers(0, len(fa), size=(n_boot, len(fa)))
    boot = fa[idx].mean(axis=1) + fb[idx].mean(axis=1) - 1
    lo, hi = np.quantile(boot, [0.025, 0.975])
    out = {"S": s, "lo": float(lo), "hi": float(hi), "n": int(both.height)}
    return out | {"boot": boot} if keep_boot else out


def _decided(df: pl.DataFrame) -> pl.DataFrame:
    """Trials whose factor detector read something (a lifted cube, an approach side, a
    rotation, a pose): the policy executed *a* variant, right or wrong."""
    if "reading" not in df.columns:
        return df.clear()
    r = pl.col("reading").cast(pl.Utf8)
    return df.filter(r.is_not_null() & (r != "None") & (r != ""))


def steerability_decided(df: pl.DataFrame, pair: tuple[str, str]) -> dict:
    """S restricted to decided trials: P(follow A | asked A, decided) + P(follow B | asked B,
    decided) - 1. The plain S counts every failed trial as "did the other one", so a weak
    policy that ignores language scores below 0; this one stays near 0 for it, and is NaN
    when either variant has no decided trial. ``n`` is the number of decided trials."""
    d = _decided(df)
    a, b = (d.filter(pl.col("variant") == v) for v in pair)
    if a.height == 0 or b.height == 0:
        return {"S": float("nan"), "n": int(d.height)}
    s = float(a["followed"].cast(pl.Float64).mean() + b["followed"].cast(pl.Float64).mean() - 1)
    return {"S": s, "n": int(d.height)}


def _group_stats(g: pl.DataFrame) -> dict:
    return {"n": g.height, "success": _rate(g, "success_end"),
            "success_once": _rate(g, "success_once"), "followed": _rate(g, "followed"),
            "credit": _mean_ci(g["credit"].to_numpy())}


def per_task(df: pl.DataFrame, seed: int = 0) -> list[dict]:
    """One row per task (ID variants) plus one per OOD variant, for one mode/guidance."""
    rng = np.random.default_rng(seed)
    rows = []
    for task in sorted(df["task"].unique().to_list()):
        t = df.filter(pl.col("task") == task)
        ind = t.filter(~pl.col("ood"))
        if ind.height:
            pair = ind["pair"].drop_nulls()
            row = {"task": task, "task_name": ind["task_name"][0], "factor": ind["factor"][0],
                   "ood": False, **_group_stats(ind)}
            if pair.len():
                a, b = pair[0].split("|")
                row["steerability"] = steerability(ind, (a, b), rng, keep_boot=True)
                row["steerability_decided"] = steerability_decided(ind, (a, b))
            rows.append(row)
        for var in sorted(t.filter(pl.col("ood"))["variant"].unique().to_list()):
            o = t.filter(pl.col("variant") == var)
            rows.append({"task": task, "task_name": f"{o['task_name'][0]}:{var}",
                         "factor": o["factor"][0], "ood": True, **_group_stats(o)})
    return rows


def summarize(df: pl.DataFrame, seed: int = 0) -> dict:
    """Per (mode, guidance): per task, per factor, ID average, OOD and all-tasks average."""
    out: dict = {"groups": []}
    ok = df.filter(pl.col("error").fill_null("") == "")
    out["errors"] = df.height - ok.height
    for (mode, g), part in sorted(ok.group_by(["mode", "guidance"]), key=lambda x: x[0]):
        tasks = per_task(part, seed)
        ind = part.filter(~pl.col("ood"))
        factors = {}
        for f in FACTORS:
            fd = ind.filter(pl.col("factor") == f)
            if fd.height:
                s = [r["steerability"]["S"] for r in tasks
                     if r["factor"] == f and not r["ood"] and "steerability" in r]
                factors[f] = {**_group_stats(fd), "S": float(np.mean(s)) if s else float("nan")}
        task_scores = [r["credit"]["mean"] for r in tasks if not r["ood"]]
        ood_scores = [r["credit"]["mean"] for r in tasks if r["ood"]]
        s_all = [r["steerability"]["S"] for r in tasks if "steerability" in r]
        s_lo, s_hi = _mean_boot_ci([r["steerability"].pop("boot") for r in tasks
                                    if "steerability" in r])
        out["groups"].append({
            "mode": mode, "guidance": g, "tasks": tasks, "factors": factors,
            "id": _group_stats(ind), "ood": _group_stats(part.filter(pl.col("ood"))),
            "all": _group_stats(part),
            "score_id": _nanmean(task_scores), "score_ood": _nanmean(ood_scores),
            "score_all": _nanmean(task_scores + ood_scores),
            "S_mean": _nanmean(s_all), "S_mean_lo": s_lo, "S_mean_hi": s_hi,
            "S_decided_mean": _nanmean([r["steerability_decided"]["S"] for r in tasks
                                        if "steerability_decided" in r]),
            "follow_factor_mean": _nanmean([v["followed"]["rate"] for v in factors.values()])})
    return out


def _mean_boot_ci(boots: list[np.ndarray]) -> tuple[float, float]:
    """95% interval of the mean S over pairs (pairs resampled independently)."""
    if not boots:
        return float("nan"), float("nan")
    lo, hi = np.quantile(np.mean(np.stack(boots), axis=0), [0.025, 0.975])
    return float(lo), float(hi)


def _nanmean(x: list[float]) -> float:
    x = [v for v in x if not math.isnan(v)]
    return float(np.mean(x)) if x else float("nan")


KEY = ["task", "variant", "episode", "mode", "guidance"]


def paired_bootstrap(a: pl.DataFrame, b: pl.DataFrame, metric: str = "followed",
                     n_boot: int = 2000, seed: int = 0) -> dict:
    """Difference ``mean(b) - mean(a)`` of ``metric`` over the trials both checkpoints ran
    (same task, variant, scene, mode, guidance), with a 95% interval from resampling whole
    scenes (task, episode) with replacement, and the share of resamples with diff <= 0."""
    j = a.select(KEY + [metric]).join(b.select(KEY + [metric]), on=KEY, suffix="_b")
    if j.height == 0:
        return {"diff": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": 0,
                "p_le_0": float("nan")}
    j = j.with_columns((pl.col(f"{metric}_b").cast(pl.Float64)
                        - pl.col(metric).cast(pl.Float64)).alias("d"))
    scenes = j.group_by(["task", "episode"]).agg(pl.col("d").sum().alias("s"),
                                                 pl.len().alias("m")).sort(["task", "episode"])
    s, m = scenes["s"].to_numpy(), scenes["m"].to_numpy().astype(float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(s), size=(n_boot, len(s)))
    boot = s[idx].sum(axis=1) / m[idx].sum(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return {"diff": float(s.sum() / m.sum()), "lo": float(lo), "hi": float(hi),
            "n": int(j.height), "scenes": len(s), "p_le_0": float((boot <= 0).mean())}
