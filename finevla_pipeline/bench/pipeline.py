"""The bench stages over one data root: what the assets and ``finevla bench`` both call.

Layout under the data root::

    bench/items/{vqa.jsonl, captions.jsonl, episodes.parquet, meta.json}
    bench/predictions/<model>/{vqa.parquet, captions.parquet, replies.parquet, meta.json}
    bench/scores.parquet  bench/judgements.parquet  bench/scores.md
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.bench.answerers import (
    Answerer,
    BenchEpisode,
    ChanceAnswerer,
    FactAnswerer,
    SignalAnswerer,
    shuffled_references,
)
from finevla_pipeline.bench.build import bench_dir, build_bench, items_dir, write_bench
from finevla_pipeline.bench.evaluate import (
    JUDGEMENT_SCHEMA,
    SCORE_SCHEMA,
    frame,
    score_model,
    wide_table,
)
from finevla_pipeline.bench.items import read_captions, read_vqa
from finevla_pipeline.bench.predict import episodes, predict
from finevla_pipeline.config import BenchModelSpec, Config
from finevla_pipeline.storage import DataRoot, atomic_dir, write_bytes, write_json, write_parquet


def build_items(cfg: Config) -> dict[str, Any]:
    root = DataRoot(cfg.root)
    return write_bench(build_bench(cfg), items_dir(root))


def load_items(cfg: Config) -> tuple[list, list]:
    d = items_dir(DataRoot(cfg.root))
    return read_vqa(d / "vqa.jsonl"), read_captions(d / "captions.jsonl")


def predictions_dir(cfg: Config, model: str) -> Path:
    return bench_dir(DataRoot(cfg.root)) / "predictions" / model


def signal_drafts(cfg: Config, eps: list[BenchEpisode]) -> dict[str, tuple[list[str], dict]]:
    """The signal annotator run on each bench episode's canonical frames (its own slots)."""
    import json

    from finevla_pipeline.annotate.drafts import DraftContext, Job, draft_episode
    from finevla_pipeline.annotate.pipeline import privileged_objects

    root = DataRoot(cfg.root)
    out: dict[str, tuple[list[str], dict]] = {}
    for source in sorted({e.source for e in eps}):
        src = cfg.source(source)
        path = root.canonical_frames(source)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found; materialize canonical_episodes for "
                                    f"partition {source!r} first")
        mine = [e for e in eps if e.source == source]
        ids = [e.episode_id for e in mine]
        frames = pl.scan_parquet(path).filter(pl.col("episode_id").is_in(ids)).collect()
        objects = privileged_objects(Path(mine[0].dataset_dir), source) if mine[0].dataset_dir \
            else {}
        ctx = DraftContext(cfg.field_map(src))
        for e in mine:
            g = frames.filter(pl.col("episode_id") == e.episode_id).sort("frame_index")
            row = draft_episode(Job(e.episode_id, e.episode_index, e.task, g,
                                    dict(objects.get(e.episode_id, {}))), ctx)
            if row["status"] == "ok":
                steps = json.loads(row["steps_json"])
                out[e.episode_id] = (list(steps.values()), json.loads(row["slots_json"]))
    return out


def make_answerer(cfg: Config, spec: BenchModelSpec, eps: list[BenchEpisode]
                  ) -> tuple[Answerer, int, Any]:
    """(answerer, episode concurrency, client to close or None)."""
    if spec.kind == "facts":
        return FactAnswerer(spec.name), 1, None
    if spec.kind == "chance":
        return ChanceAnswerer(cfg.bench.seed, spec.name, shuffled_references(eps, cfg.bench.seed)), 1, None
    if spec.kind == "signal":
        return SignalAnswerer(signal_drafts(cfg, eps), spec.name), 1, None
    from finevla_pipeline.annotate.frames import EpisodeVideos, load_frames
    from finevla_pipeline.annotate.vlm import OpenAIChatClient, ResponseCache
    from finevla_pipeline.bench.vlm_answer import VLMAnswerer

    vspec = spec.vlm
    assert vspec is not None  # BenchModelSpec validates this
    client = OpenAIChatClient(vspec, ResponseCache(DataRoot(cfg.root).cache_dir("bench_vlm")))
    videos: dict[str, EpisodeVideos] = {}

    def loader(ep: BenchEpisode):
        if ep.dataset_dir not in videos:
            videos[ep.dataset_dir] = EpisodeVideos(ep.dataset_dir)
        return load_frames(videos[ep.dataset_dir], ep.episode_id, ep.episode_index, ep.n_frames,
                           main_camera=cfg.source(ep.source).main_camera)

    return (VLMAnswerer(client, loader, spec.name, vspec.contact_sheets),
            max(1, vspec.max_concurrency), client)


def run_predictions(cfg: Config, model: str, progress: bool = False) -> dict[str, Any]:
    spec = cfg.bench.model(model)
    vqa, caps = load_items(cfg)
    eps = episodes(vqa, caps)
    answerer, workers, client = make_answerer(cfg, spec, eps)
    try:
        preds = predict(answerer, eps, workers, progress)
    finally:
        if client is not None:
            client.close()
    out = predictions_dir(cfg, model)
    failed_q = preds.vqa.filter(pl.col("status") == "failed")
    meta = {"model": model, "kind": spec.kind, "episodes": len(eps),
            "questions": preds.vqa.height, "failed_questions": failed_q.height,
            "captions": preds.captions.height,
            "failed_captions": preds.captions.filter(pl.col("status") == "failed").height,
            "failure_reasons": sorted({str(r)[:120] for r in failed_q["reason"].to_list()})[:10],
            "prompt_tokens": int(preds.replies["prompt_tokens"].sum() or 0),
            "completion_tokens": int(preds.replies["completion_tokens"].sum() or 0)}
    with atomic_dir(out) as tmp:
        write_parquet(preds.vqa, tmp / "vqa.parquet")
        write_parquet(preds.captions, tmp / "captions.parquet")
        write_parquet(preds.replies, tmp / "replies.parquet")
        write_json(meta, tmp / "meta.json")
    return meta


def make_judges(cfg: Config) -> list:
    from finevla_pipeline.bench.judges import LLMJudge, StructuredJudge

    judges: list = []
    if "structured" in cfg.bench.judges:
        judges.append(StructuredJudge(match_threshold=cfg.bench.match_threshold,
                                      partial_threshold=cfg.bench.partial_threshold))
    if "llm" in cfg.bench.judges and cfg.bench.judge_vlm is not None:
        from finevla_pipeline.annotate.vlm import OpenAIChatClient, ResponseCache

        judges.append(LLMJudge(OpenAIChatClient(
            cfg.bench.judge_vlm, ResponseCache(DataRoot(cfg.root).cache_dir("bench_judge")))))
    return judges


def run_scores(cfg: Config, models: list[str] | None = None) -> dict[str, Any]:
    """Score every configured model that has predictions; returns metadata (table incl.)."""
    vqa, caps = load_items(cfg)
    judges = make_judges(cfg)
    rows: list[dict] = []
    jrows: list[dict] = []
    scored, missing = [], []
    for m in models or [x.name for x in cfg.bench.models]:
        d = predictions_dir(cfg, m)
        if not (d / "vqa.parquet").is_file():
            missing.append(m)
            continue
        r, j = score_model(m, vqa, caps, pl.read_parquet(d / "vqa.parquet"),
                           pl.read_parquet(d / "captions.parquet"), judges,
                           cfg.bench.caption_aggregate)
        rows += r
        jrows += j
        scored.append(m)
    scores = frame(rows, SCORE_SCHEMA)
    table = wide_table(scores) if scores.height else "_(no predictions yet)_"
    base = bench_dir(DataRoot(cfg.root))
    write_parquet(scores, base / "scores.parquet")
    write_parquet(frame(jrows, JUDGEMENT_SCHEMA), base / "judgements.parquet")
    write_bytes((table + "\n").encode(), base / "scores.md")
    return {"models": scored, "missing_predictions": missing, "rows": scores.height,
            "table": table, "path": str(base / "scores.parquet")}
