"""Statistics of a trial table: Wilson intervals, steerability S per pair, the per-factor
table (ID average, OOD, all-tasks average), S among decided trials with a cluster bootstrap
interval over scene seeds, and paired bootstraps between checkpoints (of any metric, and of
S among decided trials; over scenes and over the trainer seeds of each checkpoint).

Trial tables are the frames of :func:`finevla_policy.eval.runner.trials_frame`.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass

import numpy as np
import polars as pl

from finevla_policy.eval.scoring import ROTATION_MIN_DEG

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


NO_READING = ("", "None", "none", "not lifted")


def reads_a_variant(factor: str, reading: str | None, pair: tuple[str, ...] = ()) -> bool:
    """Whether the factor detector's ``reading`` is the outcome of one of the pair's two
    variants, i.e. the policy executed *a* variant, right or wrong: a cube lifted (colour),
    an approach side of the pair (approach), a turn of at least ``ROTATION_MIN_DEG`` either
    way (rotation: a 3 deg wobble is neither), a pose of the pair after the bar was lifted
    (pose: ``not lifted`` and ``tilted`` are neither), an arm that moved the cube to a zone
    (arm). Any other factor: the reading is set."""
    r = "" if reading is None else str(reading)
    if r in NO_READING:
        return False
    if factor == "rotation":
        try:
            return abs(float(r)) >= ROTATION_MIN_DEG
        except ValueError:
            return False
    if factor in ("approach", "pose"):
        return r in pair
    if factor == "arm":
        return all(part not in NO_READING for part in r.split("->"))
    return True


def _decided(df: pl.DataFrame) -> pl.DataFrame:
    """The decided trials (:func:`reads_a_variant` of their factor, reading and pair)."""
    if "reading" not in df.columns or df.height == 0:
        return df.clear()
    keep = [reads_a_variant(f, r, tuple((p or "").split("|")))
            for f, r, p in zip(df["factor"], df["reading"].cast(pl.Utf8), df["pair"])]
    return df.filter(pl.Series(keep, dtype=pl.Boolean))


def _scene_counts(df: pl.DataFrame, pair: tuple[str, str],
                  scenes: list[int] | None = None) -> tuple[list[int], np.ndarray]:
    """Per scene (``episode``) of one task: [followed A, decided A, followed B, decided B]
    among the decided trials, a ``[scenes, 4]`` array over ``scenes`` (default: every scene
    either variant ran in, decided or not, so resampling scenes keeps undecided ones)."""
    if scenes is None:
        scenes = sorted(df.filter(pl.col("variant").is_in(list(pair)))["episode"].unique()
                        .to_list())
    pos = {e: i for i, e in enumerate(scenes)}
    out = np.zeros((len(scenes), 4))
    d = _decided(df)
    for j, v in enumerate(pair):
        part = d.filter(pl.col("variant") == v).group_by("episode").agg(
            pl.col("followed").cast(pl.Float64).sum().alias("k"), pl.len().alias("n"))
        for e, k, n in part.iter_rows():
            if e in pos:
                out[pos[e], 2 * j:2 * j + 2] = (k, n)
    return scenes, out


def _s_from_counts(c: np.ndarray) -> np.ndarray:
    """S among decided trials from summed counts ``[..., 4]``: NaN where a variant has none.
    Rounded to 12 digits, so 1/3 + 2/3 - 1 is 0 and not -5.6e-17 (an interval's end that
    lands on 0 must read as 0 for the "within its interval of 0" test)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = c[..., 0] / c[..., 1] + c[..., 2] / c[..., 3] - 1
    return np.round(np.where((c[..., 1] > 0) & (c[..., 3] > 0), s, np.nan), 12)


def _boot_counts(c: np.ndarray, rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """Cluster bootstrap: resample the scenes (rows of ``c``) with replacement, sum counts."""
    idx = rng.integers(0, len(c), size=(n_boot, len(c)))
    return c[idx].sum(axis=1)


def _undecided_reason(c: np.ndarray, pair: tuple[str, str]) -> str | None:
    if not len(c):
        return "no trials of the pair"
    tot = c.sum(axis=0)
    miss = [v for v, n in zip(pair, (tot[1], tot[3])) if n == 0]
    return (f"no decided trial for variant {', '.join(repr(v) for v in miss)} "
            f"({len(c)} scenes; no reading was an outcome of either variant)") if miss else None


def _redraw_undefined(boot: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Resamples where S is undefined (a variant drew no decided trial) are replaced by draws
    from the defined ones: the bootstrap conditioned on S being defined (rejection sampling
    without the loop), so a mean over pairs always averages the same pairs. All undefined:
    returned as is."""
    bad = np.isnan(boot)
    if bad.any() and not bad.all():
        boot = boot.copy()
        boot[bad] = rng.choice(boot[~bad], size=int(bad.sum()))
    return boot


def _percentile(boot: np.ndarray) -> tuple[float | None, float | None]:
    """95% percentile interval over the defined resamples (None, None when there is none)."""
    ok = np.round(boot[~np.isnan(boot)], 12)  # a mean over pairs adds rounding again
    if not len(ok):
        return None, None
    lo, hi = np.quantile(ok, [0.025, 0.975])
    return float(lo), float(hi)


def steerability_decided(df: pl.DataFrame, pair: tuple[str, str], n_boot: int = 2000,
                         seed: int | list[int] = 0, keep_boot: bool = False) -> dict:
    """S restricted to decided trials (:func:`reads_a_variant`): P(follow A | asked A,
    decided) + P(follow B | asked B, decided) - 1. The plain S counts every failed trial as
    "did the other one", so a weak policy that ignores language scores below 0; this one
    stays near 0 for it, and is NaN when either variant has no decided trial. ``n`` is the
    number of decided trials.

    Interval (``lo``, ``hi``): a cluster bootstrap over the pair's scenes (``n_boot``
    resamples of the shared scene seeds with replacement, S recomputed from the decided
    trials of the drawn scenes; seeded, so deterministic), the 95% percentile interval of S
    conditioned on being defined (``undefined_share``: the share of resamples where a
    variant drew no decided trial, redrawn from the defined ones). ``None`` with a
    ``reason`` when S itself is undefined."""
    scenes, c = _scene_counts(df, pair)
    tot = c.sum(axis=0)
    n = int(tot[1] + tot[3])
    reason = _undecided_reason(c, pair)
    out = {"S": float("nan"), "lo": None, "hi": None, "n": n, "n_a": int(tot[1]),
           "n_b": int(tot[3]), "scenes": len(scenes), "reason": reason,
           "undefined_share": None}
    boot = np.full(n_boot, np.nan)
    if reason is None:
        rng = np.random.default_rng(seed)
        boot = _s_from_counts(_boot_counts(c, rng, n_boot))
        undef = float(np.isnan(boot).mean())
        boot = _redraw_undefined(boot, rng)
        lo, hi = _percentile(boot)
        out |= {"S": float(_s_from_counts(tot)), "lo": lo, "hi": hi, "undefined_share": undef}
    return out | {"boot": boot} if keep_boot else out


def decided_mean(rows: list[dict]) -> dict:
    """Mean S among decided trials over pairs (the ``steerability_decided`` dicts, each kept
    with its ``boot``), with a 95% interval from the per-pair resamples (pairs resampled
    independently, each conditioned on being defined, so every resample averages the same
    pairs); ``n``: their decided trials. Pairs whose S is undefined are left out and listed
    with their reason; no pair defined gives ``None``."""
    ok = [r for r in rows if r["reason"] is None]
    excluded = [{"task": r.get("task"), "reason": r["reason"]} for r in rows
                if r["reason"] is not None]
    out = {"mean": None, "lo": None, "hi": None, "pairs": len(ok), "n": 0,
           "excluded": excluded, "reason": None}
    if not ok:
        out["reason"] = "no pair with decided trials of both variants" if rows else "no pairs"
        return out
    lo, hi = _percentile(np.mean(np.stack([r["boot"] for r in ok]), axis=0))
    return out | {"mean": round(float(np.mean([r["S"] for r in ok])), 12), "lo": lo, "hi": hi,
                  "n": int(sum(r["n"] for r in ok))}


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
                row["steerability_decided"] = steerability_decided(
                    ind, (a, b), seed=[seed, zlib.crc32(task.encode())], keep_boot=True)
            rows.append(row)
        for var in sorted(t.filter(pl.col("ood"))["variant"].unique().to_list()):
            o = t.filter(pl.col("variant") == var)
            rows.append({"task": task, "task_name": f"{o['task_name'][0]}:{var}",
                         "factor": o["factor"][0], "ood": True, **_group_stats(o)})
    return rows


def _decided_rows(tasks: list[dict], factor: str | None = None) -> list[dict]:
    return [{**r["steerability_decided"], "task": r["task_name"]} for r in tasks
            if "steerability_decided" in r and factor in (None, r["factor"])]


def _factors(ind: pl.DataFrame, tasks: list[dict]) -> dict:
    """Per ID factor: rates, mean S over its pairs and S among decided trials with its
    interval (``S_decided``: :func:`decided_mean` over the factor's pairs)."""
    factors = {}
    for f in FACTORS:
        fd = ind.filter(pl.col("factor") == f)
        if fd.height:
            s = [r["steerability"]["S"] for r in tasks
                 if r["factor"] == f and not r["ood"] and "steerability" in r]
            factors[f] = {**_group_stats(fd), "S": float(np.mean(s)) if s else float("nan"),
                          "S_decided": decided_mean(_decided_rows(tasks, f))}
    return factors


def summarize(df: pl.DataFrame, seed: int = 0) -> dict:
    """Per (mode, guidance): per task, per factor, ID average, OOD and all-tasks average."""
    out: dict = {"groups": []}
    ok = df.filter(pl.col("error").fill_null("") == "")
    out["errors"] = df.height - ok.height
    for (mode, g), part in sorted(ok.group_by(["mode", "guidance"]), key=lambda x: x[0]):
        tasks = per_task(part, seed)
        ind = part.filter(~pl.col("ood"))
        factors = _factors(ind, tasks)
        task_scores = [r["credit"]["mean"] for r in tasks if not r["ood"]]
        ood_scores = [r["credit"]["mean"] for r in tasks if r["ood"]]
        s_all = [r["steerability"]["S"] for r in tasks if "steerability" in r]
        s_lo, s_hi = _mean_boot_ci([r["steerability"].pop("boot") for r in tasks
                                    if "steerability" in r])
        pairs = _decided_rows(tasks)
        decided = decided_mean(pairs)
        for r in tasks:
            r.get("steerability_decided", {}).pop("boot", None)
        out["groups"].append({
            "mode": mode, "guidance": g, "tasks": tasks, "factors": factors,
            "id": _group_stats(ind), "ood": _group_stats(part.filter(pl.col("ood"))),
            "all": _group_stats(part),
            "score_id": _nanmean(task_scores), "score_ood": _nanmean(ood_scores),
            "score_all": _nanmean(task_scores + ood_scores),
            "S_mean": _nanmean(s_all), "S_mean_lo": s_lo, "S_mean_hi": s_hi,
            "S_decided_mean": _nanmean([r["S"] for r in pairs]),
            "S_decided_mean_ci": decided,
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


def replicate_bootstrap(a: list[pl.DataFrame], b: list[pl.DataFrame], metric: str = "credit",
                        n_boot: int = 2000, seed: int = 0) -> dict:
    """Difference of checkpoint means over training runs, ``mean_j(b_j) - mean_i(a_i)`` of
    ``metric``, where ``a`` and ``b`` hold one trial table per trainer seed of two checkpoints
    (e.g. two FG:Raw ratios) and each run's mean is over the trials that every run of both
    ran (same task, variant, scene, mode, guidance). Interval: a two-level bootstrap, each
    resample draws the runs of each side with replacement (the training run's variance) and
    the shared scenes (task, episode) once for all runs (paired); 95% percentile interval,
    the share of resamples with diff <= 0, and each run's own mean. With one run per side it
    is :func:`paired_bootstrap`'s scene bootstrap."""
    nan = float("nan")
    out = {"diff": nan, "lo": nan, "hi": nan, "n": 0, "scenes": 0, "runs_a": len(a),
           "runs_b": len(b), "p_le_0": nan, "per_run_a": [], "per_run_b": []}
    if not a or not b:
        return out
    frames = list(a) + list(b)
    keys = frames[0].select(KEY).unique()
    for f in frames[1:]:
        keys = keys.join(f.select(KEY).unique(), on=KEY)
    if keys.height == 0:
        return out
    keys = keys.sort(KEY)
    scene = keys.select(["task", "episode"]).unique().sort(["task", "episode"]).with_row_index("s")
    keys = keys.join(scene, on=["task", "episode"])  # the trials every run ran, with a scene
    m = keys.group_by("s").len().sort("s")["len"].to_numpy().astype(float)  # trials per scene
    sums = []
    for f in frames:
        j = keys.join(f.select(KEY + [metric]).unique(subset=KEY, keep="first"), on=KEY,
                      how="left")
        sums.append(j.group_by("s").agg(pl.col(metric).cast(pl.Float64).sum()).sort("s")
                    [metric].to_numpy())
    tot = np.stack(sums)  # (runs, scenes)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, tot.shape[1], size=(n_boot, tot.shape[1]))
    run_means = tot[:, idx].sum(axis=2) / m[idx].sum(axis=1)  # (runs, n_boot)
    na = len(a)
    cols = np.arange(n_boot)[:, None]
    pick_a = rng.integers(0, na, size=(n_boot, na))
    pick_b = rng.integers(0, len(b), size=(n_boot, len(b)))
    boot = (run_means[na:][pick_b, cols].mean(axis=1)
            - run_means[:na][pick_a, cols].mean(axis=1))
    own = tot.sum(axis=1) / m.sum()
    lo, hi = np.quantile(boot, [0.025, 0.975])
    return out | {"diff": float(own[na:].mean() - own[:na].mean()), "lo": float(lo),
                  "hi": float(hi), "n": int(keys.height), "scenes": int(tot.shape[1]),
                  "p_le_0": float((boot <= 0).mean()),
                  "per_run_a": [float(x) for x in own[:na]],
                  "per_run_b": [float(x) for x in own[na:]]}


def id_pair_trials(df: pl.DataFrame, mode: str, guidance: float) -> pl.DataFrame:
    """The trials of one ``mode`` / ``guidance`` that belong to an ID variant pair (no
    errors, no OOD variant)."""
    ok = df.filter((pl.col("error").fill_null("") == "") & ~pl.col("ood")
                   & pl.col("pair").is_not_null())
    return ok.filter((pl.col("mode") == mode) & (pl.col("guidance") == guidance))


def _pair_diff_boot(ta: pl.DataFrame, tb: pl.DataFrame, pair: tuple[str, str], rng,
                    n_boot: int) -> tuple[dict, np.ndarray | None]:
    """One task: S_decided(b) - S_decided(a) over the scenes both ran, and its resamples
    (the same scene draw for both checkpoints: paired)."""
    ea = set(ta.filter(pl.col("variant").is_in(list(pair)))["episode"].to_list())
    scenes = sorted(ea & set(tb.filter(pl.col("variant").is_in(list(pair)))["episode"]
                             .to_list()))
    _, ca = _scene_counts(ta, pair, scenes)
    _, cb = _scene_counts(tb, pair, scenes)
    why = [f"{name}: {r}" for name, c in (("a", ca), ("b", cb))
           if (r := _undecided_reason(c, pair)) is not None]
    row = {"scenes": len(scenes), "reason": "; ".join(why) or None}
    if why:
        return row, None
    row["diff"] = float(_s_from_counts(cb.sum(axis=0)) - _s_from_counts(ca.sum(axis=0)))
    idx = rng.integers(0, len(scenes), size=(n_boot, len(scenes)))
    boot = _s_from_counts(cb[idx].sum(axis=1)) - _s_from_counts(ca[idx].sum(axis=1))
    row["undefined_share"] = float(np.isnan(boot).mean())
    return row, _redraw_undefined(boot, rng)


def paired_bootstrap_decided(a: pl.DataFrame, b: pl.DataFrame, mode: str = "fg",
                             guidance: float = 1.0, n_boot: int = 2000, seed: int = 0) -> dict:
    """Difference of S among decided trials, checkpoint ``b`` minus ``a``: the mean over the
    ID pairs defined in both of S_decided(b) - S_decided(a), each over the scenes both ran
    (one ``mode`` / ``guidance``). Interval: per task, the shared scene seeds are resampled
    once for both checkpoints (paired cluster bootstrap, seeded; a resample where a pair is
    undefined in either is redrawn from its defined ones); 95% percentile interval of the
    mean difference and the share of resamples <= 0. Pairs undefined in either
    checkpoint are listed in ``excluded`` with the reason; none left gives ``None``."""
    ta, tb = id_pair_trials(a, mode, guidance), id_pair_trials(b, mode, guidance)
    out = {"diff": None, "lo": None, "hi": None, "p_le_0": None, "pairs": 0, "scenes": 0,
           "excluded": [], "reason": None}
    diffs, boots = [], []
    for task in sorted(set(ta["task"].to_list()) & set(tb["task"].to_list())):
        pa, pb = (t.filter(pl.col("task") == task) for t in (ta, tb))
        pair = tuple(pa["pair"][0].split("|"))
        rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
        row, boot = _pair_diff_boot(pa, pb, pair, rng, n_boot)
        out["scenes"] += row["scenes"]
        if boot is None or np.isnan(boot).all():
            out["excluded"].append({"task": task, "task_name": pa["task_name"][0],
                                    "reason": row["reason"] or "undefined in every resample"})
            continue
        diffs.append(row["diff"])
        boots.append(boot)
    if not diffs:
        return out | {"reason": "no pair with decided trials of both variants in both "
                                "checkpoints"}
    boot = np.round(np.mean(np.stack(boots), axis=0), 12)
    lo, hi = _percentile(boot)
    return out | {"diff": round(float(np.mean(diffs)), 12), "lo": lo, "hi": hi,
                  "pairs": len(diffs), "p_le_0": float((boot <= 0).mean())}
