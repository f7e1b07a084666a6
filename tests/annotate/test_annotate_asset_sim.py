"""Acceptance: ``annotation_drafts`` on a generated sim source, hybrid mode, real HTTP.

A small ManiSkill source with one camera (FineVLA-Color-v1, 2 episodes per variant,
``base_camera``) is generated and taken through ingest, canonical and dedupe once per module
with ``dg.materialize`` against a real ``DagsterInstance`` in a temporary ``DAGSTER_HOME``.
Then ``annotation_drafts`` is materialized in hybrid mode against the OpenAI-compatible test
double on 127.0.0.1 (``annotate_fake_server``): the drafts carry the VLM's wording on the
signal skeleton's step boundaries, frames travel as JPEG data URLs with their timestamps (or
as timestamped contact sheets), tokens and latency reach the asset metadata, and a second
materialization is served from the response cache. A variant has the server fail every
request of one episode: that row is ``status=failed`` with the reason, the others are ok.

Generation needs SAPIEN with a Vulkan driver: without one the module skips (the pattern of
``tests/sim/conftest.py``). About 40-120 s on two shared CPUs, most of it generation.
"""

from __future__ import annotations

import base64
import json
import re
import shutil

import dagster as dg
import polars as pl
import pytest
import yaml
from annotate_fake_server import FakeOpenAIServer

from finevla_pipeline.annotate.frames import sample_timestamps
from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.storage import DataRoot

pytestmark = [pytest.mark.slow, pytest.mark.sim]

UPSTREAM = {"raw_episodes", "canonical_episodes", "dtw_distances", "trajectory_clusters",
            "representatives"}
SIM = {"tasks": ["FineVLA-Color-v1"], "episodes_per_variant": 2, "seed": 1,
       "cameras": ["base_camera"]}
MODEL = "fake-vl-7b"
VLM_WORDS = re.compile(r"^The right arm does movement (\d+)$")
FRAME_CAPTION = re.compile(r"^MAIN view \(base_camera\) t=(\d+\.\d\d)s$")
SHEET_CAPTION = re.compile(r"^MAIN view \(base_camera\), contact sheet (\d+\.\d\d)s-(\d+\.\d\d)s \((\d+) tiles, "
                           r"time on each tile\)$")
N_STEPS = re.compile(r"There are\s+exactly (\d+) steps")


class SkeletonServer(FakeOpenAIServer):
    """The test double, answering a hybrid request with exactly the skeleton's step count.

    With ``fail_one`` every request that carries the first-seen episode's frames gets HTTP
    500 (the episodes are drafted one at a time, so that is the first representative)."""

    def __init__(self, fail_one: bool = False):
        super().__init__()
        self.fail_one = fail_one
        self.victim: str | None = None

    def _next(self, body: dict) -> tuple[str, str]:
        fp = _first_image(body)
        with self._lock:
            self.requests.append(body)
            if self.fail_one and self.victim is None and fp is not None:
                self.victim = fp
            if self.fail_one and fp is not None and fp == self.victim:
                return "500", ""
        m = N_STEPS.search(_user_text(body))
        return (f"good:{m.group(1)}" if m else "good"), ""


def _user_parts(body: dict) -> list[dict]:
    user = next(m for m in body["messages"] if m["role"] == "user")
    c = user["content"]
    return c if isinstance(c, list) else [{"type": "text", "text": c}]


def _user_text(body: dict) -> str:
    return "\n".join(p["text"] for p in _user_parts(body) if p["type"] == "text")


def _first_image(body: dict) -> str | None:
    return next((p["image_url"]["url"][-200:] for p in _user_parts(body)
                 if p["type"] == "image_url"), None)


def _images(body: dict) -> list[tuple[str, str]]:
    """(caption, data URL) per image: the caption is the text part right before it."""
    out, caption = [], ""
    for p in _user_parts(body)[1:]:
        if p["type"] == "text":
            caption = p["text"]
        else:
            out.append((caption, p["image_url"]["url"]))
    return out


def _write_config(path, data_root, vlm: dict | None) -> str:
    src = {"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef", "sim": SIM}
    if vlm is not None:
        src["vlm"] = vlm
    path.write_text(yaml.safe_dump({"data_root": str(data_root), "sources": [src]}))
    return str(path)


def _materialize(defs_assets, cfg_path: str) -> dg.ExecuteInProcessResult:
    return dg.materialize(defs_assets, partition_key="sim",
                          resources={"finevla": FineVLAResource(config_path=cfg_path)},
                          instance=dg.DagsterInstance.get())


@pytest.fixture(scope="module")
def sim_source(tmp_path_factory):
    """(work dir, data root, assets) with raw -> representatives materialized for ``sim``."""
    from finevla_policy.sim.vulkan import vulkan_status

    ok, why = vulkan_status()
    if not ok:
        pytest.skip(why)
    from finevla_pipeline.assets.annotate import annotation_drafts
    from finevla_pipeline.definitions import defs

    work = tmp_path_factory.mktemp("annotate_sim")
    home = work / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    data = work / "data"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DAGSTER_HOME", str(home))
        upstream = [a for a in defs.assets
                    if {k.to_user_string() for k in a.keys} & UPSTREAM]
        res = _materialize(upstream, _write_config(work / "base.yaml", data, None))
        assert res.success
        reps = pl.read_parquet(DataRoot(data).reps("sim")).filter(pl.col("is_representative"))
        assert reps.height >= 2, "the failure variant needs two representatives or more"
        yield work, DataRoot(data), annotation_drafts


@pytest.fixture
def fresh(sim_source):
    """No drafts and an empty response cache before each test."""
    work, root, asset = sim_source
    shutil.rmtree(root.cache_dir("vlm"), ignore_errors=True)
    root.drafts("sim").unlink(missing_ok=True)
    return work, root, asset


def _vlm(server: FakeOpenAIServer, **kw) -> dict:
    return {"base_url": server.base_url, "model": MODEL, "mode": "hybrid", "timeout_s": 20,
            "max_retries": 1, "backoff_s": 0.05, **kw}


def _meta(res: dg.ExecuteInProcessResult) -> dict:
    mat = res.asset_materializations_for_node("annotation_drafts")[0]
    return {k: v.value for k, v in mat.metadata.items()}


def _kinematic(work, root, asset) -> pl.DataFrame:
    """The signal skeleton of every representative: the same asset without an endpoint."""
    res = _materialize([asset], _write_config(work / "kin.yaml", root.root, None))
    assert res.success
    return pl.read_parquet(root.drafts("sim"))


@pytest.mark.parametrize("sheets", [False, True], ids=["frames", "contact_sheets"])
def test_hybrid_drafts_over_http_with_cache(fresh, sheets):
    work, root, asset = fresh
    kin = _kinematic(work, root, asset)
    assert (kin["status"] == "ok").all() and (kin["n_steps"] >= 4).all()
    reps = pl.read_parquet(root.reps("sim")).filter(pl.col("is_representative"))
    lengths = dict(pl.read_parquet(root.raw_index("sim")).select("episode_id", "length")
                   .iter_rows())
    with SkeletonServer() as server:
        cfg = _write_config(work / "hybrid.yaml", root.root,
                            _vlm(server, contact_sheets=sheets, max_concurrency=2))
        res = _materialize([asset], cfg)
        assert res.success
        df = pl.read_parquet(root.drafts("sim"))
        first = list(server.requests)

        # every representative drafted, by the VLM, on the skeleton's boundaries
        assert sorted(df["episode_id"]) == sorted(reps["episode_id"])
        assert (df["status"] == "ok").all(), df.select("episode_id", "reason").to_dicts()
        assert set(df["annotator"]) == {"hybrid"} and set(df["model"]) == {MODEL}
        assert all(re.fullmatch(r"fg_single_view@v\d+\+\w{8},hybrid_skeleton@v\d+\+\w{8}", v)
                   for v in df["prompt_version"]), df["prompt_version"].to_list()
        skel = {r["episode_id"]: r for r in kin.iter_rows(named=True)}
        for r in df.iter_rows(named=True):
            k = skel[r["episode_id"]]
            steps, slots = json.loads(r["steps_json"]), json.loads(r["slots_json"])
            k_steps, k_slots = json.loads(k["steps_json"]), json.loads(k["slots_json"])
            assert list(steps) == list(k_steps) and r["n_steps"] == k["n_steps"]
            assert list(steps) == [f"Step{i}" for i in range(1, r["n_steps"] + 1)]  # in order
            for i, (name, text) in enumerate(steps.items(), start=1):
                m = VLM_WORDS.match(text)
                assert m and int(m.group(1)) == i, text  # the VLM's words, in order
                assert text != k_steps[name]
                assert slots[name]["_span_s"] == k_slots[name]["_span_s"]  # fixed boundaries
                # the measured facts stay with the step
                assert slots[name].get("action_sequence") == k_slots[name].get("action_sequence")

        # one request per episode (no repair): the skeleton's boundaries and the frames
        assert len(first) == df.height
        by_ep = {}
        for body in first:
            text = _user_text(body)
            assert body["model"] == MODEL
            ep = next(e for e, k in skel.items()
                      if all(f"Step{i}: {t0:.2f}s-{t1:.2f}s;" in text
                             for i, (t0, t1) in enumerate(
                                 (v["_span_s"] for n, v in json.loads(k["slots_json"]).items()
                                  if n.startswith("Step")), start=1)))
            by_ep[ep] = body
        assert sorted(by_ep) == sorted(df["episode_id"])
        for ep, body in by_ep.items():
            ims = _images(body)
            assert ims
            for caption, url in ims:
                assert url.startswith("data:image/jpeg;base64,")
                assert base64.b64decode(url.split(",", 1)[1])[:3] == b"\xff\xd8\xff"
            want = sample_timestamps(int(lengths[ep]), 10.0, 1)
            if sheets:
                caps = [SHEET_CAPTION.match(c) for c, _ in ims]
                assert all(caps), [c for c, _ in ims]
                assert sum(int(m.group(3)) for m in caps) == len(want)
                assert float(caps[0].group(1)) == pytest.approx(want[0], abs=0.006)
                assert float(caps[-1].group(2)) == pytest.approx(want[-1], abs=0.006)
            else:
                caps = [FRAME_CAPTION.match(c) for c, _ in ims]
                assert all(caps), [c for c, _ in ims]
                got = [float(m.group(1)) for m in caps]
                assert got == pytest.approx(list(want), abs=0.006)  # 4 fps of the 10 fps grid

        meta = _meta(res)
        n = df.height
        assert meta["ok"] == n and meta["failed"] == 0 and meta["annotators"] == ["hybrid"]
        assert meta["vlm_calls"] == n and meta["cached_calls"] == 0
        assert meta["prompt_tokens"] == 100 * n and meta["completion_tokens"] == 20 * n
        assert meta["vlm_seconds"] > 0 and meta["draft_seconds"] >= meta["vlm_seconds"]
        assert meta["seconds"] > 0
        assert meta["vlm_seconds"] >= 0.05 * n  # the server takes 50 ms per request
        assert "seconds" not in df.columns  # timings live in the metadata only

        # the second materialization is served from the cache: no new request
        res2 = _materialize([asset], cfg)
        assert res2.success
        assert len(server.requests) == len(first)
        meta2 = _meta(res2)
        assert meta2["ok"] == n and meta2["vlm_calls"] == n and meta2["cached_calls"] == n
        assert meta2["vlm_seconds"] == 0
        df2 = pl.read_parquet(root.drafts("sim"))
        assert df2.select("episode_id", "steps_json", "slots_json").equals(
            df.select("episode_id", "steps_json", "slots_json"))


def test_one_episode_failing_at_the_server(fresh):
    work, root, asset = fresh
    reps = pl.read_parquet(root.reps("sim")).filter(pl.col("is_representative"))
    with SkeletonServer(fail_one=True) as server:
        cfg = _write_config(work / "fail.yaml", root.root, _vlm(server, max_concurrency=1))
        res = _materialize([asset], cfg)
        assert res.success  # a failed draft is a row, not a failed run
        df = pl.read_parquet(root.drafts("sim"))
        assert sorted(df["episode_id"]) == sorted(reps["episode_id"])  # none lost
        failed = df.filter(pl.col("status") == "failed")
        assert failed.height == 1, df.select("episode_id", "status", "reason").to_dicts()
        assert failed["episode_index"][0] == df["episode_index"].min()  # drafted first
        reason = failed["reason"][0]
        assert reason.startswith("ask: gave up after 2 attempts: HTTP 500"), reason
        assert failed["steps_json"][0] is None and failed["annotator"][0] == "hybrid"
        ok = df.filter(pl.col("status") == "ok")
        assert ok.height == df.height - 1 and ok["reason"].is_null().all()
        assert all(VLM_WORDS.match(t) for s in ok["steps_json"] for t in json.loads(s).values())
        # the failing episode was tried 1 + max_retries times; the others once each
        assert len(server.requests) == 2 + ok.height
        meta = _meta(res)
        assert meta["ok"] == ok.height and meta["failed"] == 1
        assert any("HTTP 500" in r for r in meta["failure_reasons"])

        # a failed draft is never cached: the next run asks again for it, and only for it
        res2 = _materialize([asset], cfg)
        assert res2.success and len(server.requests) == 2 + ok.height + 2
        assert _meta(res2)["cached_calls"] == ok.height
