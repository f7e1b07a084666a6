"""Build RoboFine-Bench from the data root: which episodes, their facts, their items.

An episode is a bench episode when it is in ``verified/<source>.parquet`` with
``provenance == "verified"`` (a reviewer's own decision, never propagation) and in the bench
split (``train.bench_split``: held out of every training mixture). Facts come from:

- a simulated source (``format: maniskill``): the GT per-step ``facts`` of
  ``ground_truth.parquet`` (typed reader ``finevla_policy.sim.recording.load_ground_truth``);
- any other source: the draft's slot values, but only for records the reviewer approved as
  drafted (``decision == "approved"``); a corrected record's slots were not verified, so the
  episode is left out with that reason.

Every candidate keeps a row in ``episodes.parquet`` (included or the reason it is not).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.bench.facts import EpisodeFacts, facts_from_slots, facts_from_truth
from finevla_pipeline.bench.items import (
    FORMAT_VERSION,
    CaptionItem,
    VQAItem,
    caption_items,
    vqa_items,
    write_jsonl,
)
from finevla_pipeline.config import Config, SourceConfig
from finevla_pipeline.storage import DataRoot, atomic_dir, write_json, write_parquet

MANIFEST_SCHEMA = {"episode_id": pl.String, "source": pl.String, "included": pl.Boolean,
                   "reason": pl.String, "decision": pl.String, "reviewer": pl.String,
                   "n_facts": pl.Int64, "n_questions": pl.Int64}


@dataclass
class BenchBuild:
    vqa: list[VQAItem]
    captions: list[CaptionItem]
    episodes: pl.DataFrame  # MANIFEST_SCHEMA


def bench_dir(root: DataRoot) -> Path:
    return root.root / "bench"


def items_dir(root: DataRoot) -> Path:
    return bench_dir(root) / "items"


def bench_sources(cfg: Config) -> list[SourceConfig]:
    names = cfg.bench.sources or [s.name for s in cfg.sources]
    return [cfg.source(n) for n in names]


def in_split(cfg: Config, episode_id: str) -> bool:
    from finevla_pipeline.mixtures.pool import is_bench

    return is_bench(episode_id, cfg.train)


def candidates(cfg: Config, src: SourceConfig) -> pl.DataFrame:
    """Verified (not propagated) records of ``src`` in the bench split."""
    path = DataRoot(cfg.root).verified(src.name)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; materialize verified_annotations for "
                                f"partition {src.name!r} first")
    df = pl.read_parquet(path)
    need = {"episode_id", "episode_index", "steps_json", "provenance", "decision", "task"}
    if missing := need - set(df.columns):
        raise ValueError(f"{path}: missing columns {sorted(missing)}")
    df = df.filter(pl.col("provenance") == "verified").sort("episode_index")
    return df.filter(pl.col("episode_id").map_elements(lambda e: in_split(cfg, e),
                                                        return_dtype=pl.Boolean))


def _video(cfg: Config, src: SourceConfig) -> tuple[str, dict[str, dict[str, Any]]]:
    from finevla_pipeline.review.pipeline import dataset_dir

    root = DataRoot(cfg.root)
    ddir = str(dataset_dir(cfg, src))
    idx_path = root.raw_index(src.name)
    info: dict[str, dict[str, Any]] = {}
    if idx_path.is_file():
        for r in pl.read_parquet(idx_path).iter_rows(named=True):
            info[r["episode_id"]] = {"dataset": ddir, "episode_index": int(r["episode_index"]),
                                     "frames": int(r.get("length") or 0),
                                     "fps": float(r.get("fps") or 0.0),
                                     "cameras": list(r.get("cameras") or [])}
    return ddir, info


def _steps_texts(row: dict[str, Any]) -> list[str]:
    steps = json.loads(row["steps_json"] or "{}")
    return [steps[k] for k in sorted(steps, key=lambda s: int(str(s).removeprefix("Step")))]


def _real_facts(root: DataRoot, src: SourceConfig, row: dict[str, Any]) -> EpisodeFacts | str:
    if row["decision"] != "approved":
        return f"decision {row['decision']!r}: the draft's slots were not verified as drafted"
    dpath = root.drafts(src.name)
    if not dpath.is_file():
        return f"{dpath}: no drafts table (the slots behind the verified steps)"
    d = pl.read_parquet(dpath).filter(pl.col("episode_id") == row["episode_id"])
    if d.height == 0 or not d["slots_json"][0]:
        return "no draft slots for this episode"
    try:
        return facts_from_slots(row["episode_id"], src.name, row["task"] or "",
                                json.loads(d["slots_json"][0]))
    except ValueError as err:
        return str(err)


def source_facts(cfg: Config, src: SourceConfig
                 ) -> tuple[list[tuple[EpisodeFacts, dict[str, Any]]], list[dict[str, Any]]]:
    """(facts, verified row) of the included episodes and a manifest row per candidate."""
    root = DataRoot(cfg.root)
    rows = candidates(cfg, src).to_dicts()
    ddir, video = _video(cfg, src)
    truth = {}
    if src.format == "maniskill" and rows:
        from finevla_policy.sim.recording import load_ground_truth

        truth = load_ground_truth(Path(ddir))
    out, manifest = [], []
    for r in rows:
        eid = r["episode_id"]
        ep: EpisodeFacts | str
        if src.format == "maniskill":
            t = truth.get(int(r["episode_index"]))
            ep = facts_from_truth(t, eid, src.name, r["task"] or "") if t and t.steps \
                else "no ground-truth steps for this episode"
        else:
            ep = _real_facts(root, src, r)
        ok = not isinstance(ep, str)
        manifest.append({"episode_id": eid, "source": src.name, "included": ok,
                         "reason": None if ok else ep, "decision": r["decision"],
                         "reviewer": r.get("reviewer"),
                         "n_facts": len(ep.facts) if ok else 0, "n_questions": 0})
        if ok:
            out.append((ep, {**r, "video": video.get(eid, {"dataset": ddir})}))
    return out, manifest


def build_bench(cfg: Config) -> BenchBuild:
    vqa: list[VQAItem] = []
    caps: list[CaptionItem] = []
    manifest: list[dict[str, Any]] = []
    limit = cfg.bench.max_episodes
    for src in bench_sources(cfg):
        eps, rows = source_facts(cfg, src)
        by_id = {m["episode_id"]: m for m in rows}
        for ep, row in eps[:limit] if limit else eps:
            qs = vqa_items(ep, cfg.bench.seed, ep.target, row["video"])
            by_id[ep.episode_id]["n_questions"] = len(qs)
            vqa += qs
            caps += caption_items(ep, _steps_texts(row), row["video"])
        if limit:
            for m in rows[limit:]:
                if m["included"]:
                    m.update(included=False, reason=f"over bench.max_episodes ({limit})")
        manifest += rows
    df = pl.DataFrame(manifest, schema=MANIFEST_SCHEMA, orient="row") if manifest \
        else pl.DataFrame(schema=MANIFEST_SCHEMA)
    return BenchBuild(vqa, caps, df)


def write_bench(b: BenchBuild, out: Path) -> dict[str, Any]:
    """``vqa.jsonl``, ``captions.jsonl``, ``episodes.parquet``, ``meta.json`` into ``out``."""
    with atomic_dir(out) as tmp:
        write_jsonl((q.to_dict() for q in b.vqa), tmp / "vqa.jsonl")
        write_jsonl((c.to_dict() for c in b.captions), tmp / "captions.jsonl")
        write_parquet(b.episodes, tmp / "episodes.parquet")
        meta = summary(b)
        write_json(meta, tmp / "meta.json")
    return meta


def summary(b: BenchBuild) -> dict[str, Any]:
    from collections import Counter

    inc = b.episodes.filter(pl.col("included")) if b.episodes.height else b.episodes
    return {"format_version": FORMAT_VERSION, "episodes": inc.height,
            "candidates": b.episodes.height, "questions": len(b.vqa),
            "caption_items": len(b.captions),
            "facts": sum(int(x) for x in inc["n_facts"]) if inc.height else 0,
            "by_dimension": dict(sorted(Counter(q.dimension for q in b.vqa).items())),
            "by_answer_type": dict(sorted(Counter(q.answer_type for q in b.vqa).items())),
            "skipped": {str(k): int(v) for k, v in Counter(
                b.episodes.filter(~pl.col("included"))["reason"].to_list()).items()}
            if b.episodes.height else {}}
