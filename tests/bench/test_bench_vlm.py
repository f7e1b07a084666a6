"""A VLM test double on 127.0.0.1 answers the bench through the real client
(OpenAIChatClient: retries, deadlines, cache): frames reach it as captioned images, strict
and lenient extraction differ where the answers are sloppy, and an endpoint that returns
garbage or HTTP 500 gives failed rows with reasons, one per question, nothing lost. The LLM
judge goes through the same client."""

from __future__ import annotations

import numpy as np
import pytest
from bench_fake_vlm import FakeBenchVLM
from bench_fixtures import sim_episodes

from finevla_pipeline.annotate.frames import FrameSet, ViewFrames
from finevla_pipeline.annotate.vlm import OpenAIChatClient, ResponseCache
from finevla_pipeline.bench.answerers import BenchEpisode
from finevla_pipeline.bench.evaluate import score_model
from finevla_pipeline.bench.judges import LLMJudge
from finevla_pipeline.bench.predict import predict
from finevla_pipeline.bench.vlm_answer import VLMAnswerer
from finevla_pipeline.config import VLMSpec


def synthetic_frames(ep: BenchEpisode) -> FrameSet:
    """Frame loader test double: three 32x32 frames of one main view (no video decoding),
    a square placed by the episode index so that episodes differ."""
    imgs = np.zeros((3, 32, 32, 3), np.uint8)
    x = 2 + 3 * (ep.episode_index % 8)
    imgs[:, 8:24, x:x + 6] = (200, 40, 40)
    view = ViewFrames("observation.images.base_camera", "main", np.array([0.0, 0.25, 0.5]), imgs)
    return FrameSet(ep.episode_id, (view,), 4.0)


def client(url: str, tmp_path=None) -> OpenAIChatClient:
    spec = VLMSpec(base_url=url, model="fake-bench-vl", max_retries=1, backoff_s=0.01,
                   timeout_s=10)
    return OpenAIChatClient(spec, ResponseCache(tmp_path) if tmp_path else None)


def sloppy_key(eps: list[BenchEpisode]) -> dict[str, str]:
    """The right answers; every third multiple-choice one written as "(B) because ..."."""
    key = {}
    for e in eps:
        for i, q in enumerate(e.questions):
            key[q.question_id] = (f"({q.answer}) because of the frames"
                                  if q.answer_type == "multiple_choice" and i % 3 == 0
                                  else q.answer)
    return key


def test_vlm_answers_through_the_real_client(tmp_path):
    eps = sim_episodes()[:2]
    vqa = [q for e in eps for q in e.questions]
    caps = [c for e in eps for c in e.captions]
    with FakeBenchVLM("answer", sloppy_key(eps)) as srv:
        c = client(srv.base_url, tmp_path / "cache")
        preds = predict(VLMAnswerer(c, synthetic_frames, "fake"), eps, workers=2)
        n_requests = len(srv.requests)
        predict(VLMAnswerer(c, synthetic_frames, "fake"), eps)  # served from the cache
        assert len(srv.requests) == n_requests == 3 * len(eps)  # VQA + easy + hard each
        body = srv.requests[0]
        parts = body["messages"][1]["content"]
        assert sum(p["type"] == "image_url" for p in parts) == 3
        assert any(p.get("text") == "MAIN view (base_camera) t=0.25s" for p in parts)
    assert preds.vqa.height == len(vqa) and (preds.vqa["status"] == "ok").all()
    assert preds.replies["prompt_tokens"].sum() == 100 * 3 * len(eps)
    rows, _ = score_model("fake", vqa, caps, preds.vqa, preds.captions, [])
    overall = {r["extraction"]: r["value"] for r in rows
               if r["track"] == "vqa" and r["metric"] == "overall"}
    assert overall["lenient"] == 1.0 and overall["strict"] < 0.95
    assert (preds.captions["n_steps"] == 2).all()


@pytest.mark.parametrize(("mode", "reason"), [
    ("garbage", "no answer for this question in the reply"),
    ("500", "gave up after 2 attempts: HTTP 500"),
])
def test_bad_endpoint_gives_failed_rows_with_reasons(mode, reason):
    eps = sim_episodes()[:2]
    vqa = [q for e in eps for q in e.questions]
    with FakeBenchVLM(mode) as srv:
        preds = predict(VLMAnswerer(client(srv.base_url), synthetic_frames, "fake"), eps)
        if mode == "500":
            assert len(srv.requests) == 2 * 3 * len(eps)  # each request retried once
    assert preds.vqa.height == len(vqa)
    assert set(preds.vqa["question_id"]) == {q.question_id for q in vqa}
    assert (preds.vqa["status"] == "failed").all()
    assert preds.vqa["reason"].str.starts_with(reason).all(), preds.vqa["reason"].unique()
    assert preds.captions.height == 2 * len(eps)
    assert (preds.captions["status"] == "failed").all()
    want = "caption reply: no JSON object" if mode == "garbage" else reason
    assert preds.captions["reason"].str.starts_with(want).all()
    rows, _ = score_model("fake", vqa, [], preds.vqa, preds.captions, [])
    ov = [r for r in rows if r["track"] == "vqa" and r["metric"] == "overall"]
    assert all(r["value"] == 0.0 and r["n"] == len(vqa) for r in ov)  # failed = wrong


def test_frame_loading_failure_is_a_failed_row():
    eps = sim_episodes()[:1]

    def missing(ep):
        raise FileNotFoundError(f"{ep.dataset_dir}/videos: no such file")

    with FakeBenchVLM("answer") as srv:
        preds = predict(VLMAnswerer(client(srv.base_url), missing, "fake"), eps)
        assert srv.requests == []
    assert preds.vqa["reason"].str.starts_with("frames: FileNotFoundError").all()
    assert (preds.captions["status"] == "failed").all()


def test_llm_judge_through_the_real_client():
    ep = sim_episodes()[0]
    with FakeBenchVLM("answer") as srv:
        j = LLMJudge(client(srv.base_url)).judge(ep.facts, ["The arm reaches the cube."])
        assert srv.requests[0]["messages"][0]["content"].startswith("You grade")
    assert set(j.labels) == {f.fact_id for f in ep.facts}
    assert set(j.labels.values()) == {"match"} and (j.hallucinated, j.steps) == (0, 1)
    with FakeBenchVLM("garbage") as srv:
        from finevla_pipeline.bench.judges import JudgeReplyError

        with pytest.raises(JudgeReplyError, match="no JSON object"):
            LLMJudge(client(srv.base_url)).judge(ep.facts, ["x"])
