"""The report's tables and plain-sentence findings, computed from the evaluation summaries:
the per-factor table (paper's real-robot table shape), the FG:Raw curve's shape and the
issue's targets (FG-only vs raw-only steerability, raw-only S at 0, best mixture success),
and the training-run table where a checkpoint has several trainer seeds."""

from __future__ import annotations

import math
from typing import Any

TASK_ORDER = ("color", "stack", "pose", "approach", "rotate", "arm")


def _group(summary: dict, mode: str, guidance: float = 1.0) -> dict | None:
    return next((g for g in summary["groups"]
                 if g["mode"] == mode and g["guidance"] == guidance), None)


def steer_table(evals: list[dict[str, Any]]) -> dict[str, Any]:
    """Rows: checkpoint x (mode, guidance); columns: per-task score (subgoal credit x 100),
    OOD, Avg (ID), Avg (All), mean factor follow rate, mean S."""
    tasks = [t for t in TASK_ORDER if any(
        r["task_name"] == t for e in evals for g in e["summary"]["groups"] for r in g["tasks"])]
    rows = []
    for e in evals:
        for g in e["summary"]["groups"]:
            by = {r["task_name"]: r for r in g["tasks"]}
            ood = [r for r in g["tasks"] if r["ood"]]
            rows.append({"checkpoint": f"{e['ratio']} / {e['head']}", "ratio": e["ratio"],
                         "head": e["head"], "mode": g["mode"], "guidance": g["guidance"],
                         "cells": [_pct(by[t]["credit"]["mean"]) if t in by else None
                                   for t in tasks],
                         "ood": _pct(ood[0]["credit"]["mean"]) if ood else None,
                         "avg_id": _pct(g["score_id"]), "avg_all": _pct(g["score_all"]),
                         "follow": _pct(g["follow_factor_mean"]), "S": g["S_mean"],
                         "S_lo": g.get("S_mean_lo"), "S_hi": g.get("S_mean_hi"),
                         "decided": decided_cell(g.get("S_decided_mean_ci")),
                         "success": g["id"]["success"]})
    return {"tasks": tasks, "rows": rows}


def decided_cell(ci: dict | None) -> dict[str, Any]:
    """S among decided trials for a table cell: mean, interval, pairs, and why it is
    missing (undefined, or a summary and trials table from before it existed)."""
    if ci is None:
        return {"S": None, "lo": None, "hi": None, "note": "not in this summary"}
    note = ci.get("reason")
    if note is None and ci.get("excluded"):
        note = "without " + ", ".join(e["task"] or "?" for e in ci["excluded"])
    return {"S": ci.get("mean"), "lo": ci.get("lo"), "hi": ci.get("hi"),
            "pairs": ci.get("pairs"), "n": ci.get("n"), "note": note}


def factor_table(evals: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-factor steerability: checkpoint x (mode, guidance) rows, one cell per ID factor
    with the plain S (mean over the factor's pairs) beside S among decided trials with its
    interval."""
    from finevla_policy.eval.stats import FACTORS

    present = {f for e in evals for g in e["summary"]["groups"] for f in g.get("factors", {})}
    factors = [f for f in FACTORS if f in present]
    rows = []
    for e in evals:
        for g in e["summary"]["groups"]:
            fs = g.get("factors", {})
            rows.append({"checkpoint": f"{e['ratio']} / {e['head']}", "mode": g["mode"],
                         "guidance": g["guidance"],
                         "cells": [None if f not in fs else
                                   {"S": _num(fs[f].get("S")), "followed": fs[f]["followed"],
                                    "decided": decided_cell(fs[f].get("S_decided"))}
                                   for f in factors]})
    return {"factors": factors, "rows": rows}


def _num(x: float | None) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else x


def _pct(x: float | None) -> float | None:
    v = _num(x)
    return None if v is None else 100.0 * v


def _by(evals: list[dict], head: str) -> dict[str, dict]:
    return {e["ratio"]: e["summary"] for e in evals if e["head"] == head}


def runs(e: dict[str, Any]) -> list[dict[str, Any]]:
    """The training runs (trainer seeds) of one evaluated checkpoint, the primary first."""
    return e.get("replicates") or [{"seed": None, "summary": e["summary"],
                                    "trials": e.get("trials")}]


def _per_run(e: dict[str, Any], mode: str, key: str) -> list[float]:
    """``group[key]`` of each training run of the checkpoint that has the ``mode`` group
    (plain inference), the primary first."""
    return [g[key] for r in runs(e) if (g := _group(r["summary"], mode)) is not None]


def _seed_mean(e: dict[str, Any], mode: str, key: str) -> float | None:
    """Mean over the checkpoint's training runs of ``group[key]`` (NaN runs left out)."""
    xs = [x for x in _per_run(e, mode, key) if _num(x) is not None]
    return sum(xs) / len(xs) if xs else None


def curve_shape(evals: list[dict[str, Any]], head: str) -> str | None:
    """One sentence on the FG-instruction subgoal score against the ratio for ``head`` (the
    mean over the trainer seeds of each ratio where it has several).

    A peak inside the sweep is called an inverted U only when it beats the higher end of
    the sweep beyond chance: by the paired bootstrap over the scenes both checkpoints ran
    (their ``trials.parquet``; with several trainer seeds, a two-level bootstrap over the
    seeds and the scenes), else, without trials tables, when the two 95% intervals do not
    overlap."""
    from finevla_pipeline.mixtures.ratios import RATIO_KEYS

    ents = {e["ratio"]: e for e in evals if e["head"] == head}
    by = {k: e["summary"] for k, e in ents.items()}
    pts = [(k, v) for k, e in ents.items()
           if (v := _seed_mean(e, "fg", "score_id")) is not None]
    pts = sorted(pts, key=lambda p: RATIO_KEYS.index(p[0]))
    if len(pts) < 3:
        return f"{head}: {len(pts)} ratio(s) evaluated, too few to see a curve's shape."
    best = max(pts, key=lambda p: p[1])
    ends = (pts[0][1], pts[-1][1])
    if best[0] not in (pts[0][0], pts[-1][0]) and best[1] > max(ends):
        end = pts[0] if ends[0] >= ends[1] else pts[-1]
        d = _paired_credit(evals, head, end[0], best[0])
        n_runs = (len(runs(ents[end[0]])), len(runs(ents[best[0]])))
        if d is not None:
            within = d["lo"] <= 0.0
            over = (f"{d['scenes']} shared scenes" if n_runs == (1, 1) else
                    f"{n_runs[0]} + {n_runs[1]} training runs and {d['scenes']} shared scenes")
            why = (f"paired difference {100 * d['diff']:+.1f} [{100 * d['lo']:+.1f}, "
                   f"{100 * d['hi']:+.1f}] over {over}")
        else:
            lo, hi = _credit_bound(by[best[0]], "lo"), _credit_bound(by[end[0]], "hi")
            within = lo is not None and hi is not None and lo <= hi
            why = "95% intervals overlap" if within else "95% intervals apart"
        if within:
            return (f"{head}: flat at the top, not an inverted U: the FG-instruction score "
                    f"is highest at {best[0]} ({100 * best[1]:.1f}) but not beyond chance "
                    f"above {end[0]} ({100 * end[1]:.1f}; {why}).")
        seeds = ("one training seed per ratio: the interval covers the scenes, not the "
                 "training run" if n_runs == (1, 1) else
                 "the interval covers the training runs and the scenes")
        return (f"{head}: the FG-instruction score peaks inside the sweep at {best[0]} "
                f"({100 * best[1]:.1f} vs {100 * ends[0]:.1f} at {pts[0][0]} and "
                f"{100 * ends[1]:.1f} at {pts[-1][0]}; against {end[0]}: {why}): an "
                f"inverted U like the paper's, for these checkpoints ({seeds}).")
    return (f"{head}: no inverted U: the best FG-instruction score is at the end of the "
            f"sweep ({best[0]}, {100 * best[1]:.1f}).")


def _paired_credit(evals: list[dict[str, Any]], head: str, a: str, b: str) -> dict | None:
    """Subgoal credit of checkpoint ``b`` minus ``a`` (FG instruction, plain inference, ID
    trials) by the paired bootstrap over shared scenes, or, where either has several
    training runs, the two-level bootstrap over runs and scenes (the difference of run
    means); None without every run's trials table."""
    import polars as pl

    from finevla_policy.eval.stats import id_pair_trials, paired_bootstrap, replicate_bootstrap

    paths = _trials_paths(evals, head)
    ta, tb = paths.get(a) or [None], paths.get(b) or [None]
    if None in ta or None in tb:
        return None
    ta, tb = ([id_pair_trials(pl.read_parquet(p), "fg", 1.0) for p in ps] for ps in (ta, tb))
    if len(ta) == len(tb) == 1:
        d = paired_bootstrap(ta[0], tb[0], "credit")
    else:
        d = replicate_bootstrap(ta, tb, "credit")
    return None if d["n"] == 0 else d


def _trials_paths(evals: list[dict[str, Any]], head: str) -> dict[str, list[str | None]]:
    """ratio -> the trials.parquet of each training run (None where a run has none), for
    ``head``, the primary first."""
    return {e["ratio"]: [r.get("trials") for r in runs(e)] for e in evals if e["head"] == head}


def seed_table(evals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Checkpoints with several training runs (trainer seeds): per run the FG-instruction
    success, subgoal score, follow rate and S among decided trials; the mean and the range
    over runs. Empty when every checkpoint has one run."""
    out = []
    for e in evals:
        rs = runs(e)
        if len(rs) < 2:
            continue
        cells = []
        for r in rs:
            g = _group(r["summary"], "fg")
            if g is None:
                continue
            cells.append({"seed": r["seed"], "success": g["id"]["success"]["rate"],
                          "n": g["id"]["success"]["n"], "score": g["score_id"],
                          "follow": g["follow_factor_mean"],
                          "S_decided": decided_cell(g.get("S_decided_mean_ci"))["S"]})
        if len(cells) < 2:
            continue
        row = {"checkpoint": f"{e['ratio']} / {e['head']}", "ratio": e["ratio"],
               "head": e["head"], "runs": cells}
        for k in ("success", "score", "follow"):
            xs = [c[k] for c in cells if _num(c[k]) is not None]
            row[k] = {"mean": sum(xs) / len(xs), "min": min(xs), "max": max(xs)} if xs else None
        out.append(row)
    return out


def _credit_bound(summary: dict, side: str) -> float | None:
    """The FG group's in-distribution subgoal-credit interval bound (None if absent)."""
    g = _group(summary, "fg")
    return ((g or {}).get("id") or {}).get("credit", {}).get(side)


def targets(evals: list[dict[str, Any]], head: str) -> list[dict[str, Any]]:
    """The issue's targets for ``head`` with measured values and pass/fail."""
    by = _by(evals, head)
    out = []
    fg, raw = by.get("fg_only"), by.get("raw_only")
    if fg and raw and _group(fg, "fg") and _group(raw, "fg"):
        ents = {e["ratio"]: e for e in evals if e["head"] == head}
        follow = {k: _per_run(ents[k], "fg", "follow_factor_mean")
                  for k in ("fg_only", "raw_only")}
        d = (sum(follow["fg_only"]) / len(follow["fg_only"])
             - sum(follow["raw_only"]) / len(follow["raw_only"]))
        value = f"{100 * d:+.1f} points"
        if max(len(v) for v in follow.values()) > 1:
            value += (" (mean over training runs: fg_only "
                      + ", ".join(f"{100 * x:.1f}" for x in follow["fg_only"]) + "; raw_only "
                      + ", ".join(f"{100 * x:.1f}" for x in follow["raw_only"]) + ")")
        out.append({"target": "FG-only beats raw-only on factor follow rate by >= 30 points",
                    "value": value, "passed": bool(d >= 0.30)})
        out += _decided_diff(evals, head)
    if raw and _group(raw, "fg"):
        out += _zero_targets(_group(raw, "fg"))
    mixes = {k: _group(s, "raw") for k, s in by.items() if k not in ("raw_only", "fg_only")}
    mixes = {k: g for k, g in mixes.items() if g is not None}
    if raw and _group(raw, "raw") and mixes:
        best = max(mixes, key=lambda k: mixes[k]["id"]["success"]["rate"])
        b, r = mixes[best]["id"]["success"]["rate"], _group(raw, "raw")["id"]["success"]["rate"]
        out.append({"target": "best mixture's raw-instruction success >= raw-only's",
                    "value": f"{best}: {100 * b:.1f}% vs raw-only {100 * r:.1f}%",
                    "passed": bool(b >= r)})
    return out


ZERO_TARGET = "S of raw-only is within its interval of 0"


def _zero_targets(g: dict) -> list[dict[str, Any]]:
    """The raw-only zero test twice, said which is which: the plain S over every trial, and
    S among decided trials (``passed`` None when that one is undefined or not computed)."""
    lo, hi = g.get("S_mean_lo", math.nan), g.get("S_mean_hi", math.nan)
    out = [{"target": f"{ZERO_TARGET} (plain S, every trial)", "metric": "S",
            "value": f"S = {g['S_mean']:.2f} [{lo:.2f}, {hi:.2f}]",
            "passed": bool(lo <= 0 <= hi)}]
    d = decided_cell(g.get("S_decided_mean_ci"))
    if d["lo"] is None:
        value, passed = f"undefined: {d['note']}", None
    else:
        value = f"S_decided = {d['S']:.2f} [{d['lo']:.2f}, {d['hi']:.2f}], {_n(d['pairs'], 'pair')}"
        value += f" ({d['note']})" if d["note"] else ""
        passed = bool(d["lo"] <= 0 <= d["hi"])
    out.append({"target": f"{ZERO_TARGET} (S among decided trials)", "metric": "S_decided",
                "value": value, "passed": passed})
    return out


def _decided_diff(evals: list[dict[str, Any]], head: str) -> list[dict[str, Any]]:
    """FG-only minus raw-only in S among decided trials (FG instruction), the paired
    bootstrap over the scenes both ran: stated beside the follow-rate target, not a target
    of its own (``passed`` None)."""
    import polars as pl

    from finevla_policy.eval.stats import paired_bootstrap_decided

    paths = {k: v[0] for k, v in _trials_paths(evals, head).items()}  # the primary runs
    if not (paths.get("fg_only") and paths.get("raw_only")):
        return []
    d = paired_bootstrap_decided(pl.read_parquet(paths["raw_only"]),
                                 pl.read_parquet(paths["fg_only"]), mode="fg")
    if d["diff"] is None:
        value = f"undefined: {d['reason']}"
    else:
        value = (f"{d['diff']:+.2f} [{d['lo']:.2f}, {d['hi']:.2f}] over {_n(d['pairs'], 'pair')}"
                 f", {d['scenes']} shared scenes; P(diff <= 0) = {d['p_le_0']:.2f}")
        if d["excluded"]:
            value += " (without " + ", ".join(e["task_name"] for e in d["excluded"]) + ")"
    if any(len(runs(e)) > 1 for e in evals if e["head"] == head
           and e["ratio"] in ("fg_only", "raw_only")):
        value += " (first trainer seed of each end only)"
    return [{"target": "FG-only minus raw-only in S among decided trials (FG instruction, "
                       "paired bootstrap over shared scenes; stated, not a target)",
             "metric": "S_decided", "value": value, "passed": None}]


def _n(k: int, word: str) -> str:
    return f"{k} {word}{'' if k == 1 else 's'}"
