"""verified_annotations (asset + propagation), the verdict sensor, the FG export (the sim oracle:
test_review_oracle.py)."""

from __future__ import annotations

import json

import dagster as dg
import polars as pl
import pytest

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.review import (
    review_queue,
    review_verdicts_sensor,
    sensor_result,
    verified_annotations,
)
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.importer import import_drafts

ALL_PASS = {k: "pass" for k in DIMENSION_KEYS}


def _by_episode(store, source):
    return {it.episode_id: it for it in store.queue(source=source, status=None)}


def _approve_g1(store) -> None:
    items = _by_episode(store, "g1")
    rep = items["g1/0"]
    steps = list(rep.draft_steps.values())
    steps[1] = "Grasp the red cube from above."
    assert store.decide(rep.id, "alice", "correct", base_version=rep.version, steps=steps,
                        verdicts={**ALL_PASS, "contact_region": "fail"}).ok
    assert store.decide(items["g1/1"].id, "bob", "reject", base_version=1, steps=None,
                        verdicts=ALL_PASS, note="blue is wrong").ok


def test_verified_asset_with_propagation(env, dagster_home) -> None:
    res = FineVLAResource(config_path=str(env.config_path))
    store = env.store()
    out = dg.materialize([review_queue, verified_annotations], partition_key="g1",
                         resources={"finevla": res}, selection=[review_queue])
    assert out.success
    _approve_g1(store)
    out = dg.materialize([review_queue, verified_annotations], partition_key="g1",
                         resources={"finevla": res}, selection=[verified_annotations])
    assert out.success
    df = pl.read_parquet(env.root.verified("g1"))
    # approved rep 0 + member 2 (DTW 0.5 <= 1.0); member 3 (5.0) stays unlabelled; 1 rejected
    assert df["episode_id"].to_list() == ["g1/0", "g1/2"]
    rep, member = df.row(0, named=True), df.row(1, named=True)
    assert rep["provenance"] == "verified" and rep["reviewer"] == "alice"
    assert rep["decision"] == "corrected" and rep["edit_distance"] == 2
    assert json.loads(rep["steps_json"])["Step2"] == "Grasp the red cube from above."
    assert rep["verdict_contact_region"] == "fail" and rep["verdict_temporal_order"] == "pass"
    assert rep["verified_at"] is not None
    assert member["provenance"] == "propagated" and member["dtw_distance"] == 0.5
    assert member["max_distance"] == 1.0 and member["representative_episode_id"] == "g1/0"
    assert member["steps_json"] == rep["steps_json"]
    # why the member may carry the label: its own signals agree with the representative's
    assert member["propagation_reason"].startswith("facts agree: ")
    assert "arm=left" in member["propagation_reason"]
    mat = out.asset_materializations_for_node("verified_annotations")[0]
    assert mat.metadata["propagation_gate"].value["refused_members"] == 0
    checks = out.get_asset_check_evaluations()
    assert [(c.check_name, c.passed) for c in checks] == [
        ("propagated_labels_match_ground_truth", True)]  # g1 has no ground truth


def test_sensor_requests_run_for_source_with_new_verdict(env) -> None:
    res = FineVLAResource(config_path=str(env.config_path))
    store = env.store()
    import_drafts(store, env.root, "g1")
    import_drafts(store, env.root, "sim")
    ctx = dg.build_sensor_context(resources={"finevla": res})
    first = review_verdicts_sensor(ctx)
    assert first.run_requests == []  # imports are not verdicts
    it = _by_episode(store, "g1")["g1/0"]
    assert store.decide(it.id, "alice", "approve", base_version=1, steps=None,
                        verdicts=ALL_PASS).ok
    second = review_verdicts_sensor(dg.build_sensor_context(resources={"finevla": res}))
    assert [r.partition_key for r in second.run_requests] == ["g1"]
    third = review_verdicts_sensor(dg.build_sensor_context(
        cursor=second.cursor, resources={"finevla": res}))
    assert third.run_requests == []
    sim0 = _by_episode(store, "sim")["sim/0"]
    store.decide(sim0.id, "alice", "approve", base_version=1, steps=None, verdicts=ALL_PASS)
    fourth = review_verdicts_sensor(dg.build_sensor_context(
        cursor=second.cursor, resources={"finevla": res}))
    assert [r.partition_key for r in fourth.run_requests] == ["sim"]
    # sources outside the partitions are never requested
    assert sensor_result({"gone": 5}, None, ["g1"]).run_requests == []


def test_export_is_a_loadable_lerobot_dataset(env, tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from finevla_pipeline.review.export import export_fg

    store = env.store()
    import_drafts(store, env.root, "g1")
    _approve_g1(store)
    verified = review_pipeline.build_verified(store, env.cfg, env.cfg.source("g1"))
    out = tmp_path / "export"
    counts = export_fg(env.dataset_dir, verified, out, repo_id="finevla/g1_fg")
    assert counts["labelled_episodes"] == 2 and counts["episodes"] == 4
    ds = LeRobotDataset("finevla/g1_fg", root=out)
    assert ds.meta.total_episodes == 4 and "fg_instruction" in ds.meta.features
    first = ds[0]
    assert first["task"] == "put the red cube in the green zone"
    assert first["fg_instruction"].startswith("Move the gripper above the red cube. Grasp the "
                                              "red cube from above.")
    assert first["fg_provenance"] == "verified"
    assert first["observation.images.cam"].shape == (3, 64, 64)
    ep2 = ds[2 * 20 + 3]
    assert ep2["episode_index"] == 2 and ep2["fg_provenance"] == "propagated"
    ep3 = ds[3 * 20]
    assert ep3["fg_instruction"] == "" and ep3["fg_provenance"] == ""


def test_propagation_uses_nearest_verified_representative():
    """Two representatives in one cluster: a member takes the nearest one that is verified,
    with the distance to *that* representative, and stays unlabelled beyond the maximum."""
    from finevla_pipeline.review.propagate import GateResult, propagate

    clusters = pl.DataFrame({
        "episode_id": ["s/0", "s/1", "s/2", "s/3"],
        "episode_index": [0, 1, 2, 3],
        "task": ["t"] * 4,
        "cluster": ["c/0"] * 4,
        "is_representative": [True, True, False, False],
        "rep_episode_ids": [["s/0", "s/1"]] * 4,
        "rep_distances": [[0.0, 0.9], [0.9, 0.0], [0.2, 0.6], [2.5, 3.0]],
        "dist_to_rep": [0.0, 0.0, 0.2, 2.5],
    })
    # only s/1 (the farther rep for member s/2) is verified
    rows = [{"episode_id": "s/1", "episode_index": 1, "task": "t", "steps_json": "{}"}]
    asked = []

    def agreeing_gate_double(rep_row, member):  # a test double of the facts gate
        asked.append((rep_row["episode_id"], member))
        return GateResult(True, "facts agree: (test double)")

    out = propagate(rows, clusters, decided_episodes={"s/1"}, max_distance=1.0,
                    gate=agreeing_gate_double).rows
    assert [r["episode_id"] for r in out] == ["s/2"]
    assert asked == [("s/1", "s/2")]  # s/3 is beyond the distance: the gate is not asked
    assert out[0]["representative_episode_id"] == "s/1"
    assert out[0]["dtw_distance"] == 0.6  # distance to s/1, not to the nearer unverified s/0
    assert out[0]["provenance"] == "propagated"
    assert out[0]["propagation_reason"] == "facts agree: (test double)"
    refusing = propagate(rows, clusters, {"s/1"}, 1.0,
                         gate=lambda r, m: GateResult(False, "arm: left vs right"))
    assert refusing.rows == [] and refusing.refused == [
        {"episode_id": "s/2", "representative_episode_id": "s/1", "dtw_distance": 0.6,
         "reason": "arm: left vs right"}]


def test_sensor_cursor_only_advances_for_requested_sources() -> None:
    # "later" has verdicts but is not a partition yet: no run, and the cursor must not
    # swallow its verdicts (once it is a partition, they are requested)
    first = sensor_result({"g1": 3, "later": 7}, None, ["g1"])
    assert [r.partition_key for r in first.run_requests] == ["g1"]
    assert json.loads(first.cursor) == {"g1": 3}
    after = sensor_result({"g1": 3, "later": 7}, first.cursor, ["g1", "later"])
    assert [r.partition_key for r in after.run_requests] == ["later"]
    assert json.loads(after.cursor) == {"g1": 3, "later": 7}
    assert sensor_result({"g1": 3, "later": 7}, after.cursor, ["g1", "later"]).run_requests == []
    # a replaced review store restarts its ids: a smaller newest id is new as well
    reset = sensor_result({"g1": 1}, after.cursor, ["g1", "later"])
    assert [r.run_key for r in reset.run_requests] == ["verified:g1:1"]
    with pytest.raises(ValueError, match="unreadable cursor"):
        sensor_result({"g1": 1}, "not json", ["g1"])


def test_sensor_runs_cover_verified_and_export():
    from finevla_pipeline.definitions import defs

    graph = defs.resolve_asset_graph()
    keys = review_verdicts_sensor.asset_selection.resolve(graph)
    assert {k.to_user_string() for k in keys} == {"verified_annotations", "fg_lerobot_dataset"}
