"""The drafts table ``drafts/<source>.parquet``: one row per representative episode.

Columns: ``episode_id, episode_index, task, annotator (kinematic|vlm|hybrid), model,
prompt_version, steps_json ({"Step1": ...}), slots_json ({"Step1": {dimension: {slot:
value}, "_span_s": [t0, t1]}}), n_steps, words, raw_words, status (ok|failed), reason,
prompt_tokens, completion_tokens, vlm_calls, cached_calls, vlm_seconds (endpoint latency,
retries included; 0 for cache hits), seconds (the whole draft)``. Every requested
episode gets a row: a failure is a row with its reason, never a missing row.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import polars as pl

from finevla_pipeline.annotate.frames import FrameSet
from finevla_pipeline.annotate.hybrid import build_request, draft_with_vlm
from finevla_pipeline.annotate.kinematic import KinParams, annotate_signals, signals_from_frames
from finevla_pipeline.annotate.prompts import prompt_version
from finevla_pipeline.annotate.render import skeleton_draft
from finevla_pipeline.annotate.schema import (
    Draft,
    SchemaError,
    Step,
    count_words,
    dumps,
    validate_draft,
)
from finevla_pipeline.annotate.vlm import ChatClient
from finevla_pipeline.config import FieldMap

KINEMATIC_VERSION = "kinematic@v1"
SCHEMA = {
    "episode_id": pl.String, "episode_index": pl.Int64, "task": pl.String,
    "annotator": pl.String, "model": pl.String, "prompt_version": pl.String,
    "steps_json": pl.String, "slots_json": pl.String, "n_steps": pl.Int64, "words": pl.Int64,
    "raw_words": pl.Int64, "status": pl.String, "reason": pl.String,
    "prompt_tokens": pl.Int64, "completion_tokens": pl.Int64, "vlm_calls": pl.Int64,
    "cached_calls": pl.Int64, "vlm_seconds": pl.Float64, "seconds": pl.Float64,
}
FrameLoader = Callable[[str, int, int], FrameSet]  # (episode_id, episode_index, n_frames)


@dataclass(frozen=True)
class Job:
    episode_id: str
    episode_index: int
    task: str
    frames: pl.DataFrame  # this episode's canonical rows
    objects: dict[str, str] = field(default_factory=dict)
    landmarks: dict[str, list[float]] = field(default_factory=dict)  # other objects' start xyz


@dataclass
class DraftContext:
    field_map: FieldMap
    client: ChatClient | None = None
    mode: str = "kinematic"  # kinematic | vlm | hybrid
    frame_loader: FrameLoader | None = None
    contact_sheets: bool = False
    params: KinParams = field(default_factory=KinParams)


def _row(job: Job, **kw: Any) -> dict[str, Any]:
    base = {k: None for k in SCHEMA}
    base.update(episode_id=job.episode_id, episode_index=job.episode_index, task=job.task,
                raw_words=count_words(job.task), prompt_tokens=0, completion_tokens=0,
                vlm_calls=0, cached_calls=0, vlm_seconds=0.0, n_steps=0, words=0)
    base.update(kw)
    return base


def _in_step_order(obj: dict[str, Any]) -> str:
    """Canonical JSON with the top-level keys kept in step order (Step2 before Step10)."""
    return "{" + ",".join(f"{dumps(k)}:{dumps(v)}" for k, v in obj.items()) + "}"


def _draft_cells(d: Draft) -> dict[str, Any]:
    return {"steps_json": _in_step_order(d.steps_json()),
                "slots_json": _in_step_order(d.slots_json()), "n_steps": len(d.steps), "words": d.words}


def draft_episode(job: Job, ctx: DraftContext) -> dict[str, Any]:
    """One row of the drafts table; never raises for a per-episode problem."""
    t0 = time.perf_counter()
    try:
        sig = signals_from_frames(job.frames, ctx.field_map, job.objects, job.landmarks)
        skeleton = annotate_signals(sig, ctx.params)
        kin = skeleton_draft(job.episode_id, skeleton)
        if ctx.mode == "kinematic" or ctx.client is None:
            if not skeleton:
                return _row(job, annotator="kinematic", prompt_version=KINEMATIC_VERSION,
                            status="failed", reason="no movement found in the signals",
                            seconds=round(time.perf_counter() - t0, 3))
            validate_draft(kin)
            return _row(job, annotator="kinematic", prompt_version=KINEMATIC_VERSION,
                        status="ok", seconds=round(time.perf_counter() - t0, 3),
                        **_draft_cells(kin))
        return _vlm_row(job, ctx, kin, skeleton, t0)
    except (ValueError, KeyError, FileNotFoundError, OSError, SchemaError) as err:
        return _row(job, annotator=ctx.mode, status="failed",
                    reason=f"{type(err).__name__}: {err}",
                    model=ctx.client.model if ctx.client else None,
                    seconds=round(time.perf_counter() - t0, 3))


def _vlm_row(job: Job, ctx: DraftContext, kin: Draft, skeleton: list, t0: float) -> dict[str, Any]:
    if ctx.frame_loader is None:
        raise ValueError("a VLM mode needs a frame loader (the source has no videos?)")
    if ctx.mode == "hybrid" and not skeleton:
        return _row(job, annotator="hybrid", model=ctx.client.model, status="failed",
                    reason="hybrid: the signals give no step skeleton",
                    seconds=round(time.perf_counter() - t0, 3))
    fs = ctx.frame_loader(job.episode_id, job.episode_index, job.frames.height)
    req, names, expected = build_request(job.task, fs, ctx.mode, skeleton or None,
                                         ctx.contact_sheets)
    out = draft_with_vlm(ctx.client, req, expected, names)
    common = {"annotator": ctx.mode, "model": ctx.client.model,
                  "prompt_version": prompt_version(*out.prompts), "reason": out.reason,
                  "prompt_tokens": out.prompt_tokens, "completion_tokens": out.completion_tokens,
                  "vlm_calls": out.calls, "cached_calls": out.cached_calls,
                  "vlm_seconds": round(out.seconds, 3)}
    if out.status != "ok" or out.texts is None:
        return _row(job, status="failed", seconds=round(time.perf_counter() - t0, 3), **common)
    if ctx.mode == "hybrid":
        steps = tuple(Step(t, s.slots, s.start_s, s.end_s) for t, s in zip(out.texts, kin.steps,
                                                                            strict=True))
    else:
        steps = tuple(Step(t) for t in out.texts)
    d = Draft(job.episode_id, steps)
    validate_draft(d)
    return _row(job, status="ok", seconds=round(time.perf_counter() - t0, 3), **common,
                **_draft_cells(d))


def draft_all(jobs: list[Job], ctx: DraftContext, max_concurrency: int = 1) -> pl.DataFrame:
    """Rows for every job, in job order (episode-parallel when a VLM is used)."""
    workers = max(1, max_concurrency) if ctx.client is not None else 1
    if workers == 1:
        rows = [draft_episode(j, ctx) for j in jobs]
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            rows = list(pool.map(lambda j: draft_episode(j, ctx), jobs))
    return pl.DataFrame(rows, schema=SCHEMA, orient="row").sort("episode_index") if rows \
        else pl.DataFrame(schema=SCHEMA)


def jobs_from_tables(reps: pl.DataFrame, frames: pl.DataFrame,
                     objects: dict[str, dict[str, str]] | None = None,
                     landmarks: dict[str, dict[str, list[float]]] | None = None) -> list[Job]:
    """Jobs for the representatives (``is_representative``) found in the canonical frames."""
    if "is_representative" in reps.columns:
        reps = reps.filter(pl.col("is_representative"))
    reps = reps.unique("episode_id", keep="first").sort("episode_id")
    wanted = set(reps["episode_id"].to_list())
    by_ep = {str(k[0]): g for k, g in frames.filter(pl.col("episode_id").is_in(wanted))
             .sort("frame_index").group_by(["episode_id"], maintain_order=True)}
    jobs = []
    for r in reps.iter_rows(named=True):
        eid = r["episode_id"]
        g = by_ep.get(eid)
        if g is None:
            g = frames.clear()
        idx = int(g["episode_index"][0]) if g.height else int(eid.rsplit("/", 1)[-1])
        jobs.append(Job(eid, idx, str(r.get("task") or ""), g, dict((objects or {}).get(eid, {})),
                        dict((landmarks or {}).get(eid, {}))))
    return sorted(jobs, key=lambda j: j.episode_index)


def summarize(df: pl.DataFrame) -> dict[str, Any]:
    """Asset metadata: counts, failures, words raw vs FG and their ratio, tokens, seconds."""
    ok = df.filter(pl.col("status") == "ok")
    raw_w = float(ok["raw_words"].mean() or 0.0) if ok.height else 0.0
    fg_w = float(ok["words"].mean() or 0.0) if ok.height else 0.0
    reasons = df.filter(pl.col("status") == "failed")["reason"].to_list()
    return {
        "episodes": df.height, "ok": ok.height, "failed": df.height - ok.height,
        "failure_reasons": sorted({str(r)[:120] for r in reasons})[:10],
        "annotators": sorted(set(df["annotator"].drop_nulls().to_list())),
        "avg_steps": round(float(ok["n_steps"].mean() or 0.0), 2) if ok.height else 0.0,
        "avg_words_raw": round(raw_w, 2), "avg_words_fg": round(fg_w, 2),
        "density_ratio": round(fg_w / raw_w, 2) if raw_w else None,
        "prompt_tokens": int(df["prompt_tokens"].sum() or 0),
        "completion_tokens": int(df["completion_tokens"].sum() or 0),
        "vlm_calls": int(df["vlm_calls"].sum() or 0),
        "cached_calls": int(df["cached_calls"].sum() or 0),
        "vlm_seconds": round(float(df["vlm_seconds"].sum() or 0.0), 3),
        "draft_seconds": round(float(df["seconds"].sum() or 0.0), 3),
    }
