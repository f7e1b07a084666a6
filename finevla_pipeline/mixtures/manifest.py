"""The mixture manifest (SPEC §9): one row per candidate draw with its probability.

``sampling`` (the paper's main text): each draw comes from the FG dataset with probability
p = a/(a+b), uniformly over its (episode, FG instruction) rows, else uniformly from the raw
dataset (every usable episode with its original instruction).

``pairing``: each draw picks a usable episode uniformly; an episode with an FG instruction
is paired with it with probability p, else with its raw instruction.

The FG dataset is ``fg_set: representatives`` (episodes whose own verified FG record has
provenance ``verified``) or ``verified`` (plus the ``propagated`` cluster members).
"""

from __future__ import annotations

import polars as pl

from finevla_pipeline.mixtures.ratios import Ratio

MANIFEST_SCHEMA: dict[str, pl.DataType] = {
    "episode_id": pl.String(), "source": pl.String(), "instruction_kind": pl.String(),
    "instruction": pl.String(), "weight": pl.Float64(), "episode_index": pl.Int64(),
    "length": pl.Int64(), "has_fg": pl.Boolean(), "fg_provenance": pl.String(),
}
MODES = ("sampling", "pairing")


class MixtureError(ValueError):
    """A mixture cannot be built as configured (e.g. no FG instruction for an FG ratio)."""


def usable(pool: pl.DataFrame, fg_set: str) -> pl.DataFrame:
    """The included episodes, with ``has_fg``: an FG instruction in the chosen FG set."""
    if fg_set not in ("representatives", "verified"):
        raise MixtureError(f"train.fg_set: expected representatives or verified, got {fg_set!r}")
    allowed = ["verified"] if fg_set == "representatives" else ["verified", "propagated"]
    return pool.filter(pl.col("excluded").is_null()).with_columns(
        has_fg=pl.col("fg_instruction").is_not_null()
        & pl.col("fg_provenance").is_in(allowed))


def _rows(eps: pl.DataFrame, kind: str, weight: pl.Expr) -> pl.DataFrame:
    text = "fg_instruction" if kind == "fg" else "raw_instruction"
    return eps.select(
        "episode_id", "source", pl.lit(kind).alias("instruction_kind"),
        pl.col(text).alias("instruction"), weight.cast(pl.Float64).alias("weight"),
        "episode_index", "length", "has_fg",
        pl.when(pl.col("has_fg")).then(pl.col("fg_provenance")).alias("fg_provenance"))


def build_manifest(pool: pl.DataFrame, ratio: Ratio, mode: str, fg_set: str) -> pl.DataFrame:
    """Manifest rows of ``ratio`` (schema :data:`MANIFEST_SCHEMA`), zero-weight rows left out,
    weights summing to 1, sorted by source, episode index, kind (fg first)."""
    if mode not in MODES:
        raise MixtureError(f"train.mode: expected one of {MODES}, got {mode!r}")
    eps = usable(pool, fg_set)
    fg_eps = eps.filter(pl.col("has_fg"))
    if eps.height == 0:
        raise MixtureError(f"mixture {ratio.key}: no usable episode (all excluded: "
                           f"{_reasons(pool)})")
    if ratio.needs_fg and fg_eps.height == 0:
        raise MixtureError(f"mixture {ratio.key}: no episode has an FG instruction in the "
                           f"FG set {fg_set!r} (materialize verified_annotations, or use "
                           "raw_only)")
    p = ratio.fg_fraction
    parts = []
    if mode == "sampling":
        if p > 0:
            parts.append(_rows(fg_eps, "fg", pl.lit(p / fg_eps.height)))
        if p < 1:
            parts.append(_rows(eps, "raw", pl.lit((1 - p) / eps.height)))
    else:
        n = eps.height
        if p > 0:
            parts.append(_rows(fg_eps, "fg", pl.lit(p / n)))
        raw_w = pl.when(pl.col("has_fg")).then(pl.lit((1 - p) / n)).otherwise(pl.lit(1 / n))
        parts.append(_rows(eps, "raw", raw_w).filter(pl.col("weight") > 0))
    out = pl.concat(parts).filter(pl.col("weight") > 0)
    out = out.with_columns(pl.col("weight") / pl.col("weight").sum())
    return out.sort("source", "episode_index", "instruction_kind").select(
        list(MANIFEST_SCHEMA)).cast(MANIFEST_SCHEMA)


def _reasons(pool: pl.DataFrame) -> dict[str, int]:
    return {str(k): int(v) for k, v in pool.group_by("excluded").len().iter_rows()}


def expected_fg_fraction(manifest: pl.DataFrame, mode: str) -> float:
    """The FG fraction the weights give: of all draws (sampling) or, in pairing mode, of the
    draws of episodes that have an FG instruction (the per-trajectory fraction)."""
    m = manifest if mode == "sampling" else manifest.filter(pl.col("has_fg"))
    total = float(m["weight"].sum())
    if total <= 0:
        return 0.0
    return float(m.filter(pl.col("instruction_kind") == "fg")["weight"].sum()) / total
