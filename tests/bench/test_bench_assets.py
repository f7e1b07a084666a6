"""Acceptance: the bench assets on a generated sim source, through a real Dagster instance.

A small ManiSkill source (FineVLA-Color-v1, 2 episodes per variant, one 64 px camera) goes through the source stages (ingest ... verified annotations by the sim
oracle) and then ``bench_items``, every ``bench_predictions`` partition (the three
baselines and a VLM: the test double on 127.0.0.1, fed real decoded frames) and
``bench_scores`` (structured judge and the LLM judge, the same double), all with ``dg.materialize`` against a ``DagsterInstance`` in a temporary
``DAGSTER_HOME``. The run happens in a subprocess because the model partitions are read
from ``$FINEVLA_CONFIG`` when the code location loads. Then ``finevla bench build`` is run
from the shell and must write the same items.

Needs SAPIEN with a Vulkan driver (skips without one). About 3 min on two shared CPUs (most of it generation).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import dagster as dg
import polars as pl
import pytest
import yaml
from bench_fake_vlm import FakeBenchVLM

REPO = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.sim]
SOURCE_STAGES = ["raw_episodes", "canonical_episodes", "dtw_distances", "trajectory_clusters",
                 "representatives", "annotation_drafts", "review_queue", "verified_annotations"]
MODELS = ["signal", "facts", "chance", "fake-vl"]
RUN = """
import dagster as dg
from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.definitions import defs

def pick(*names):
    return [a for a in defs.assets if {k.to_user_string() for k in a.keys} & set(names)]

res = {"finevla": FineVLAResource()}
inst = dg.DagsterInstance.get()
assert dg.materialize(pick(*%(stages)r), partition_key="sim", resources=res, instance=inst,
                      selection=%(stages)r).success
checks = [c for c in defs.asset_checks if any(k.name == "bench_items_valid" for k in c.check_keys)]
assert dg.materialize(pick("bench_items") + checks, resources=res, instance=inst).success
for m in %(models)r:
    assert dg.materialize(pick("bench_predictions"), partition_key=m, resources=res,
                          instance=inst).success
assert dg.materialize(pick("bench_scores"), resources=res, instance=inst).success
"""


def _config(path: Path, data: Path, url: str) -> Path:
    path.write_text(yaml.safe_dump({
        "data_root": str(data),
        "sources": [{"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef",
                     "sim": {"tasks": ["FineVLA-Color-v1"],
                             "episodes_per_variant": 2, "seed": 1, "image_size": 64,
                             "cameras": ["base_camera"]}}],
        "train": {"bench_split": {"fraction": 0.99}},
        "bench": {"models": [{"name": "signal", "kind": "signal"},
                             {"name": "facts", "kind": "facts"},
                             {"name": "chance", "kind": "chance"},
                             {"name": "fake-vl", "kind": "vlm",
                              "vlm": {"base_url": url, "model": "fake-bench-vl",
                                      "max_retries": 1, "backoff_s": 0.05,
                                      "timeout_s": 60, "max_concurrency": 2}}],
                  "judges": ["structured", "llm"],
                  "judge_vlm": {"base_url": url, "model": "fake-judge", "max_retries": 1,
                                "backoff_s": 0.05, "timeout_s": 60}},
    }))
    return path


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    from finevla_policy.sim.vulkan import vulkan_status

    ok, why = vulkan_status()
    if not ok:
        pytest.skip(why)
    work = tmp_path_factory.mktemp("bench_e2e")
    home = work / "dagster_home"
    home.mkdir()
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    with FakeBenchVLM("answer") as srv:
        cfg = _config(work / "finevla.yaml", work / "data", srv.base_url)
        env = {**os.environ, "FINEVLA_CONFIG": str(cfg), "DAGSTER_HOME": str(home),
               "OMP_NUM_THREADS": "1"}
        proc = subprocess.run([sys.executable, "-c", RUN % {"stages": SOURCE_STAGES,
                                                            "models": MODELS}],
                              env=env, cwd=REPO, capture_output=True, text=True, timeout=900,
                              check=False)
        assert proc.returncode == 0, (proc.stdout + proc.stderr)[-5000:]
        requests = list(srv.requests)
    return work, work / "data" / "bench", home, cfg, requests


def test_items_written_as_documented(bench_run):
    _, bench, _, _, _ = bench_run
    items = bench / "items"
    vqa = [json.loads(x) for x in (items / "vqa.jsonl").read_text().splitlines()]
    caps = [json.loads(x) for x in (items / "captions.jsonl").read_text().splitlines()]
    eps = pl.read_parquet(items / "episodes.parquet")
    verified = pl.read_parquet(bench.parent / "verified" / "sim.parquet")
    own = verified.filter(pl.col("provenance") == "verified")
    assert set(eps["episode_id"]) == set(own["episode_id"])  # no propagated record
    assert eps["included"].all() and len(vqa) > 20 and len(caps) == 2 * eps.height
    assert {q["episode_id"] for q in vqa} == set(eps["episode_id"])
    assert {q["answer_type"] for q in vqa} == {"multiple_choice", "yes_no", "number"}
    q = vqa[0]
    assert set(q) >= {"question_id", "dimension", "answer_type", "question", "options",
                      "answer", "evidence", "span_s", "video"}
    assert Path(q["video"]["dataset"]).is_dir() and q["video"]["frames"] > 0
    assert json.loads((items / "meta.json").read_text())["questions"] == len(vqa)


def test_scores_table_for_every_model(bench_run):
    _, bench, _, _, _ = bench_run
    s = pl.read_parquet(bench / "scores.parquet")
    assert set(s["model"]) == set(MODELS)
    ov = {(r["model"], r["extraction"]): r["value"] for r in s.filter(
        (pl.col("track") == "vqa") & (pl.col("metric") == "overall")).iter_rows(named=True)}
    assert ov[("facts", "strict")] == 1.0
    assert ov[("chance", "strict")] < 0.6
    cap = s.filter((pl.col("track") == "caption") & (pl.col("model") == "facts"))
    assert cap.filter(pl.col("metric") == "overall")["value"].min() == pytest.approx(1.0)
    assert set(s["track"]) == {"vqa", "caption", "text", "judge_agreement"}
    llm = s.filter((pl.col("track") == "caption") & (pl.col("judge") == "llm") &
                   (pl.col("model") == "facts") & (pl.col("metric") == "coverage"))
    assert llm["value"].to_list() == [1.0, 1.0]  # the double labels every fact "match"
    agree = s.filter((pl.col("track") == "judge_agreement") & (pl.col("metric") == "agreement")
                     & (pl.col("model") == "facts"))
    assert agree["value"].min() == pytest.approx(1.0)  # the structured judge agrees there
    assert "| facts | 100.0 |" in (bench / "scores.md").read_text()


def test_vlm_partition_saw_real_frames(bench_run):
    _, bench, _, _, requests = bench_run
    preds = pl.read_parquet(bench / "predictions" / "fake-vl" / "vqa.parquet")
    assert (preds["status"] == "ok").all()  # the double answers "A" to everything
    mc = preds.filter(pl.col("answer_type") == "multiple_choice")
    assert set(mc["strict"]) == {"A"} and preds.filter(
        pl.col("answer_type") != "multiple_choice")["strict"].is_null().all()
    parts = requests[0]["messages"][1]["content"]
    images = [p for p in parts if p["type"] == "image_url"]
    assert images and images[0]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert any(str(p.get("text", "")).startswith("MAIN view (base_camera) t=") for p in parts)


def test_materializations_recorded_in_the_instance(bench_run, monkeypatch):
    _, _, home, _, _ = bench_run
    monkeypatch.setenv("DAGSTER_HOME", str(home))
    inst = dg.DagsterInstance.get()
    ev = inst.get_latest_materialization_event(dg.AssetKey("bench_scores"))
    meta = ev.asset_materialization.metadata
    assert "| facts |" in meta["table"].value
    parts = inst.get_materialized_partitions(dg.AssetKey("bench_predictions"))
    assert parts == set(MODELS)
    check = inst.event_log_storage.get_latest_asset_check_execution_by_key(
        [dg.AssetCheckKey(dg.AssetKey("bench_items"), "bench_items_valid")])
    rec = next(iter(check.values()))
    assert rec.status.value == "SUCCEEDED" and rec.event.asset_check_evaluation.passed


def test_cli_build_writes_the_same_items(bench_run, tmp_path):
    _, bench, _, cfg, _ = bench_run
    before = (bench / "items" / "vqa.jsonl").read_bytes()
    exe = str(Path(sys.executable).with_name("finevla"))
    proc = subprocess.run([exe, "bench", "build", "--config", str(cfg)], capture_output=True,
                          text=True, timeout=300, check=False,
                          env={**os.environ, "DAGSTER_HOME": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["questions"] > 0
    assert (bench / "items" / "vqa.jsonl").read_bytes() == before  # deterministic
