"""Run one answerer over the bench: three tables, one row per question / caption / request.

- ``vqa.parquet``: ``question_id, episode_id, source, dimension, answer_type, raw, strict,
  lenient, status, reason`` (``raw`` is the reply's string for the question, ``strict`` and
  ``lenient`` its two normalisations; ``status=failed`` with the reason when the request
  failed or the reply had no answer for the question; every question has a row);
- ``captions.parquet``: ``item_id, episode_id, source, setting, steps_json, n_steps,
  status, reason``;
- ``replies.parquet``: ``episode_id, request, status, reason, text, prompt_tokens,
  completion_tokens, seconds, cached``.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import polars as pl

from finevla_pipeline.bench.answerers import Answerer, BenchEpisode, EpisodeAnswers
from finevla_pipeline.bench.extract import normalise, reply_answers
from finevla_pipeline.bench.items import CaptionItem, VQAItem

VQA_SCHEMA = {"question_id": pl.String, "episode_id": pl.String, "source": pl.String,
              "dimension": pl.String, "answer_type": pl.String, "raw": pl.String,
              "strict": pl.String, "lenient": pl.String, "status": pl.String,
              "reason": pl.String}
CAPTION_SCHEMA = {"item_id": pl.String, "episode_id": pl.String, "source": pl.String,
                  "setting": pl.String, "steps_json": pl.String, "n_steps": pl.Int64,
                  "status": pl.String, "reason": pl.String}
REPLY_SCHEMA = {"episode_id": pl.String, "request": pl.String, "status": pl.String,
                "reason": pl.String, "text": pl.String, "prompt_tokens": pl.Int64,
                "completion_tokens": pl.Int64, "seconds": pl.Float64, "cached": pl.Boolean}


@dataclass
class Predictions:
    vqa: pl.DataFrame
    captions: pl.DataFrame
    replies: pl.DataFrame


def episodes(vqa: Sequence[VQAItem], captions: Sequence[CaptionItem]) -> list[BenchEpisode]:
    """Group the items per episode (order: first appearance in the files)."""
    qs: dict[str, list[VQAItem]] = defaultdict(list)
    cs: dict[str, list[CaptionItem]] = defaultdict(list)
    order: dict[str, None] = {}
    for q in vqa:
        qs[q.episode_id].append(q)
        order[q.episode_id] = None
    for c in captions:
        cs[c.episode_id].append(c)
        order[c.episode_id] = None
    out = []
    for eid in order:
        first = (qs[eid] or cs[eid])[0]
        video = first.video or {}
        task = next((c.instruction for c in cs[eid] if c.instruction), "") or ""
        out.append(BenchEpisode(eid, int(video.get("episode_index", eid.rsplit("/", 1)[-1])),
                                first.source, task, str(video.get("dataset", "")),
                                int(video.get("frames", 0)), tuple(qs[eid]), tuple(cs[eid])))
    return out


def vqa_rows(ep: BenchEpisode, ans: EpisodeAnswers) -> list[dict]:
    ids = [q.question_id for q in ep.questions]
    strict = reply_answers(ans.vqa.text, ids, "strict") if ans.vqa.status == "ok" else {}
    lenient = reply_answers(ans.vqa.text, ids, "lenient") if ans.vqa.status == "ok" else {}
    rows = []
    for q in ep.questions:
        raw = strict.get(q.question_id, lenient.get(q.question_id))
        reason = ans.vqa.reason if ans.vqa.status != "ok" else (
            None if raw is not None else "no answer for this question in the reply")
        rows.append({"question_id": q.question_id, "episode_id": ep.episode_id,
                     "source": ep.source, "dimension": q.dimension,
                     "answer_type": q.answer_type, "raw": raw,
                     "strict": normalise(strict.get(q.question_id), q.answer_type, q.options,
                                         "strict"),
                     "lenient": normalise(raw, q.answer_type, q.options, "lenient"),
                     "status": "ok" if reason is None else "failed", "reason": reason})
    return rows


def caption_rows(ep: BenchEpisode, ans: EpisodeAnswers) -> list[dict]:
    rows = []
    for c in ep.captions:
        reply, steps = ans.captions.get(c.setting, (None, []))
        status = reply.status if reply is not None else "failed"
        reason = (reply.reason if reply is not None else "no caption produced") \
            if status != "ok" else None
        rows.append({"item_id": c.item_id, "episode_id": ep.episode_id, "source": ep.source,
                     "setting": c.setting,
                     "steps_json": json.dumps({f"Step{i + 1}": s for i, s in enumerate(steps)}),
                     "n_steps": len(steps), "status": status, "reason": reason})
    return rows


def reply_rows(ep: BenchEpisode, ans: EpisodeAnswers) -> list[dict]:
    pairs = [("vqa", ans.vqa)] + [(f"caption_{s}", r) for s, (r, _) in ans.captions.items()]
    return [{"episode_id": ep.episode_id, "request": name, "status": r.status,
             "reason": r.reason, "text": r.text, "prompt_tokens": r.prompt_tokens,
             "completion_tokens": r.completion_tokens, "seconds": r.seconds,
             "cached": r.cached} for name, r in pairs]


def predict(answerer: Answerer, eps: Sequence[BenchEpisode], workers: int = 1,
            progress: bool = False) -> Predictions:
    """Answer every episode (``workers`` episodes at a time for a VLM)."""
    from tqdm import tqdm

    def one(ep: BenchEpisode) -> tuple[BenchEpisode, EpisodeAnswers]:
        return ep, answerer.answer(ep)

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        results = list(tqdm(pool.map(one, eps), total=len(eps), disable=not progress,
                            desc=f"bench {answerer.name}", unit="ep"))
    v, c, r = [], [], []
    for ep, ans in results:
        v += vqa_rows(ep, ans)
        c += caption_rows(ep, ans)
        r += reply_rows(ep, ans)
    return Predictions(pl.DataFrame(v, schema=VQA_SCHEMA, orient="row") if v else pl.DataFrame(schema=VQA_SCHEMA),
                       pl.DataFrame(c, schema=CAPTION_SCHEMA, orient="row") if c else pl.DataFrame(schema=CAPTION_SCHEMA),
                       pl.DataFrame(r, schema=REPLY_SCHEMA, orient="row") if r else pl.DataFrame(schema=REPLY_SCHEMA))
