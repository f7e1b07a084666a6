"""The OpenAI-compatible client against a real local HTTP server (a test double)."""

from __future__ import annotations

import json
import logging
import time

import pytest
from annotate_fake_server import FakeOpenAIServer
from annotate_synth import PICK_PLACE, eef_field_map, episode, tiny_frameset, to_frames

from finevla_pipeline.annotate.drafts import DraftContext, Job, draft_all
from finevla_pipeline.annotate.hybrid import build_request, draft_with_vlm
from finevla_pipeline.annotate.vlm import (
    ChatRequest,
    ImagePart,
    OpenAIChatClient,
    ResponseCache,
    VLMConfigError,
    VLMError,
)
from finevla_pipeline.config import VLMSpec

pytestmark = pytest.mark.timeout(60)
KEY = "sk-test-SECRET-1234"


def spec(server, **kw):
    base = {"base_url": server.base_url, "model": "fake-vl", "api_key_env": "FINEVLA_TEST_KEY",
                "timeout_s": 2.0, "max_retries": 3, "max_concurrency": 2, "backoff_s": 0.01}
    base.update(kw)
    return VLMSpec(**base)


@pytest.fixture(autouse=True)
def _key(monkeypatch):
    monkeypatch.setenv("FINEVLA_TEST_KEY", KEY)


def req(marker: str, n_images: int = 2) -> ChatRequest:
    return ChatRequest("system", f"episode [[{marker}]]",
                       tuple(ImagePart(bytes([i, 1, 2]), f"t={i}") for i in range(n_images)))


def test_good_reply_carries_images_key_and_tokens():
    with FakeOpenAIServer() as srv:
        c = OpenAIChatClient(spec(srv))
        out = c.complete(req("a"))
        assert json.loads(out.text)["Step1"].startswith("The right arm")
        assert (out.prompt_tokens, out.completion_tokens, out.attempts) == (100, 20, 1)
        body = srv.requests[0]
        urls = [p["image_url"]["url"] for p in body["messages"][1]["content"]
                if p["type"] == "image_url"]
        assert len(urls) == 2 and all(u.startswith("data:image/jpeg;base64,") for u in urls)
        assert srv.headers[0]["Authorization"] == f"Bearer {KEY}"
        assert KEY not in repr(c) and body["model"] == "fake-vl"


def test_fenced_reply_with_thinking_parses_without_repair():
    with FakeOpenAIServer({"f": ["fenced"]}) as srv:
        out = draft_with_vlm(OpenAIChatClient(spec(srv)), req("f"), None, ["fg_single_view"])
        assert out.status == "ok" and not out.repaired and out.calls == 1
        assert len(out.texts) == 3


def test_broken_json_is_repaired_once():
    with FakeOpenAIServer({"b": ["broken", "good:2"]}) as srv:
        out = draft_with_vlm(OpenAIChatClient(spec(srv)), req("b"), None, ["fg_single_view"])
        assert out.status == "ok" and out.repaired and out.calls == 2
        assert out.texts == ["The right arm does movement 1 [[b]]",
                             "The right arm does movement 2 [[b]]"]
        repair = srv.requests[1]
        assert "image_url" not in json.dumps(repair)  # the repair is text-only
        assert out.prompt_tokens == 200


def test_broken_twice_fails_with_reason():
    with FakeOpenAIServer({"bb": ["broken"]}) as srv:
        out = draft_with_vlm(OpenAIChatClient(spec(srv)), req("bb"), None, ["fg_single_view"])
        assert out.status == "failed" and out.calls == 2
        assert out.reason.startswith("invalid reply after one repair: no JSON object")


def test_hybrid_step_count_mismatch_is_repaired_with_the_count():
    with FakeOpenAIServer({"h": ["good:5", "good:3"]}) as srv:
        out = draft_with_vlm(OpenAIChatClient(spec(srv)), req("h"), 3, ["fg_single_view"])
        assert out.status == "ok" and out.repaired
        assert "exactly 3 steps" in json.dumps(srv.requests[1])


def test_429_and_500_are_retried_within_bounds():
    with FakeOpenAIServer({"r": ["429", "500", "good"], "x": ["500"]}) as srv:
        c = OpenAIChatClient(spec(srv, max_retries=3))
        assert c.complete(req("r")).attempts == 3
        with pytest.raises(VLMError, match=r"gave up after 4 attempts: HTTP 500") as e:
            c.complete(req("x"))
        assert e.value.attempts == 4 and srv.count("x") == 4


def test_client_errors_are_not_retried():
    with FakeOpenAIServer({"u": ["401"]}) as srv:
        with pytest.raises(VLMError, match="HTTP 401"):
            OpenAIChatClient(spec(srv)).complete(req("u"))
        assert srv.count("u") == 1


def test_dropped_connection_is_retried():
    with FakeOpenAIServer({"d": ["drop", "drop", "good"]}) as srv:
        out = OpenAIChatClient(spec(srv)).complete(req("d"))
        assert out.attempts == 3


@pytest.mark.parametrize("behaviour", ["stall", "trickle"])
def test_never_hangs_past_the_timeout(behaviour):
    with FakeOpenAIServer({"s": [behaviour]}) as srv:
        c = OpenAIChatClient(spec(srv, timeout_s=0.6, max_retries=1))
        t0 = time.monotonic()
        out = draft_with_vlm(c, req("s"), None, ["fg_single_view"])
        took = time.monotonic() - t0
    assert out.status == "failed" and "timeout" in out.reason
    assert took < 2 * 0.6 + 0.1 + 1.5, took  # two attempts, tiny backoff, slack


def test_cache_avoids_rebilling(tmp_path):
    with FakeOpenAIServer() as srv:
        c = OpenAIChatClient(spec(srv), cache=ResponseCache(tmp_path))
        first = c.complete(req("c"))
        again = c.complete(req("c"))
        assert again.cached and again.text == first.text and len(srv.requests) == 1
        other = ChatRequest("system", "episode [[c]]", (ImagePart(b"different", "t=0"),))
        assert not c.complete(other).cached and len(srv.requests) == 2
        c2 = OpenAIChatClient(spec(srv, model="other-model"), cache=ResponseCache(tmp_path))
        assert not c2.complete(req("c")).cached
        assert not any(KEY in p.read_text() for p in tmp_path.rglob("*.json"))


def test_missing_key_env_names_the_variable(monkeypatch):
    monkeypatch.delenv("FINEVLA_TEST_KEY")
    with pytest.raises(VLMConfigError, match="FINEVLA_TEST_KEY"):
        OpenAIChatClient(VLMSpec(base_url="http://127.0.0.1:9", model="m",
                                 api_key_env="FINEVLA_TEST_KEY"))


def test_concurrent_drafts_bounded_and_none_lost(caplog):
    caplog.set_level(logging.DEBUG)
    behaviours = ["good", "fenced", "broken", "429", "500", "drop", "stall", "good"]
    scripts = {f"ep{i}": [b] if b not in ("429", "500", "drop") else [b, "good"]
               for i, b in enumerate(behaviours)}
    fm = eef_field_map()
    jobs = []
    for i in range(len(behaviours)):
        sig = episode({"main": PICK_PLACE}, eid=f"synth/{i}")
        jobs.append(Job(f"synth/{i}", i, f"pick the cube [[ep{i}]]", to_frames(sig, i)))
    with FakeOpenAIServer(scripts) as srv:
        client = OpenAIChatClient(spec(srv, timeout_s=0.8, max_retries=1, max_concurrency=2))
        ctx = DraftContext(fm, client, mode="vlm",
                           frame_loader=lambda eid, idx, n: tiny_frameset(eid))
        t0 = time.monotonic()
        df = draft_all(jobs, ctx, max_concurrency=4)
        assert time.monotonic() - t0 < 20
        assert srv.max_in_flight <= 2
    assert df.height == 8 and df["episode_id"].to_list() == [f"synth/{i}" for i in range(8)]
    status = dict(zip(df["episode_id"], df["status"], strict=True))
    assert [status[f"synth/{i}"] for i in range(8)] == ["ok", "ok", "failed", "ok", "ok", "ok",
                                                       "failed", "ok"]
    reasons = df.filter(df["status"] == "failed")["reason"].to_list()
    assert any("invalid reply after one repair" in r for r in reasons)
    assert any("timeout" in r for r in reasons)
    assert KEY not in caplog.text and not any(KEY in r for r in reasons)
    assert set(df["annotator"]) == {"vlm"} and set(df["model"]) == {"fake-vl"}


def test_hybrid_request_lists_the_skeleton():
    from finevla_pipeline.annotate.kinematic import annotate_signals

    sig = episode({"main": PICK_PLACE})
    skel = annotate_signals(sig)
    fs = tiny_frameset(views=("observation.images.front", "observation.images.wrist"))
    request, names, expected = build_request("pick up the cube", fs, "hybrid", skel)
    assert names == ["fg_multi_view", "hybrid_skeleton"] and expected == len(skel)
    assert f"exactly {len(skel)} steps" in request.user
    assert "Step1: 0." in request.user and "primitive=approach" in request.user
    captions = [im.caption for im in request.images]
    assert captions[0].startswith("MAIN view (front) t=0.00s")
    assert captions[-1].startswith("WRIST view (wrist)")
    with pytest.raises(ValueError, match="hybrid mode needs"):
        build_request("x", fs, "hybrid", [])
