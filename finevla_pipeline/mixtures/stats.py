"""Per-mixture statistics: counts, exclusions, and instruction lengths in words and in
tokens of the policy's text encoder (the MiniLM tokenizer, ``finevla_policy.text``), with
how many instructions a 48- and a 77-token tokenizer would truncate (LeRobot's smolvla and
pi0 default to 48 tokens; CLIP-style encoders stop at 77)."""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

TOKEN_LIMITS = (48, 77)


def count_tokens(texts: list[str]) -> list[int]:
    """Tokens per text, [CLS]/[SEP] included, under the policy's MiniLM tokenizer."""
    from finevla_policy.text import count_tokens as policy_count_tokens

    return policy_count_tokens(texts) if texts else []


def _summary(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"mean": 0.0, "median": 0.0, "p90": 0.0, "max": 0.0}
    return {"mean": round(float(values.mean()), 2), "median": float(np.median(values)),
            "p90": round(float(np.percentile(values, 90)), 2), "max": float(values.max())}


def length_table(manifest: pl.DataFrame) -> pl.DataFrame:
    """One row per manifest row: kind, weight, words, tokens."""
    texts = manifest["instruction"].to_list()
    uniq = list(dict.fromkeys(texts))
    tokens = dict(zip(uniq, count_tokens(uniq), strict=True))
    return pl.DataFrame({
        "instruction_kind": manifest["instruction_kind"], "weight": manifest["weight"],
        "words": [len(t.split()) for t in texts], "tokens": [tokens[t] for t in texts]},
        schema={"instruction_kind": pl.String, "weight": pl.Float64, "words": pl.Int64,
                "tokens": pl.Int64})


def length_stats(manifest: pl.DataFrame) -> dict[str, dict[str, Any]]:
    """Per kind (``fg``, ``raw``, ``all``): rows, words/tokens summaries, and per token
    limit the rows that would be truncated and the share of draws (by weight) they carry."""
    table = length_table(manifest)
    out: dict[str, dict[str, Any]] = {}
    for kind in ("fg", "raw", "all"):
        t = table if kind == "all" else table.filter(pl.col("instruction_kind") == kind)
        tok = t["tokens"].to_numpy()
        w = t["weight"].to_numpy()
        entry: dict[str, Any] = {"rows": t.height, "words": _summary(t["words"].to_numpy()),
                                 "tokens": _summary(tok)}
        for limit in TOKEN_LIMITS:
            over = tok > limit
            entry[f"truncated_at_{limit}"] = int(over.sum())
            entry[f"truncated_draw_share_at_{limit}"] = round(float(w[over].sum()), 6)
        out[kind] = entry
    return out


def length_markdown(lengths: dict[str, dict[str, Any]]) -> str:
    """The length statistics as a markdown table (one line per kind)."""
    cols = ["kind", "rows", "words mean", "words max", "tokens mean", "tokens p90",
            "tokens max"] + [f"> {n} tok" for n in TOKEN_LIMITS]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for kind, e in lengths.items():
        cells = [kind, e["rows"], e["words"]["mean"], e["words"]["max"], e["tokens"]["mean"],
                 e["tokens"]["p90"], e["tokens"]["max"]]
        cells += [f"{e[f'truncated_at_{n}']} ({100 * e[f'truncated_draw_share_at_{n}']:.1f}% "
                  "of draws)" for n in TOKEN_LIMITS]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def mixture_stats(manifest: pl.DataFrame, pool: pl.DataFrame, meta: dict[str, Any]
                  ) -> dict[str, Any]:
    """stats.json: ``meta`` (ratio, mode, fg_set, seed...), counts, exclusions, lengths."""
    kinds = manifest.group_by("instruction_kind").agg(pl.len(), pl.col("weight").sum())
    by_kind = {k: {"rows": int(n), "weight": round(float(w), 6)} for k, n, w in kinds.iter_rows()}
    excluded = pool.filter(pl.col("excluded").is_not_null())
    return {
        **meta,
        "rows": manifest.height,
        "episodes": manifest["episode_id"].n_unique(),
        "episodes_with_fg": int(manifest.filter(pl.col("has_fg"))["episode_id"].n_unique()),
        "frames": int(manifest.unique("episode_id")["length"].sum()),
        "by_kind": by_kind,
        "by_source": {s: int(n) for s, n in
                      manifest.group_by("source").agg(pl.col("episode_id").n_unique())
                      .sort("source").iter_rows()},
        "pool_episodes": pool.height,
        "excluded": {str(r): int(n) for r, n in
                     excluded.group_by("excluded").len().sort("excluded").iter_rows()},
        "lengths": length_stats(manifest),
    }
