"""verified_annotations (asset + propagation), the verdict sensor, the FG export, the oracle."""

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
from finevla_pipeline.review import oracle, service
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
    verified = service.build_verified(store, env.cfg, env.cfg.source("g1"))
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


def test_sim_oracle_approves_or_corrects_from_ground_truth(env) -> None:
    sim_dir = env.root.raw_dataset_dir("sim")
    # the layout of finevla_policy.sim.recording.ground_truth_row (structured step records)
    records = json.dumps([{"name": "grasp", "arm": "main", "start": 0, "end": 8, "facts": {}},
                          {"name": "place", "arm": "main", "start": 8, "end": 20, "facts": {}}])
    pl.DataFrame({"episode_id": [f"sim/{i}" for i in range(4)], "episode_index": [0, 1, 2, 3],
                  "variant": ["red"] * 4, "steps": [records] * 4,
                  "fg_instruction": ["Pick up the red cube and place it in the green zone."] * 4}
                 ).write_parquet(sim_dir / oracle.GROUND_TRUTH_FILE)
    store = env.store()
    report = service.import_source(store, env.cfg, env.cfg.source("sim"))
    assert report["inserted"] == 3
    assert report["oracle"]["approved"] == 1 and report["oracle"]["corrected"] == 2
    items = _by_episode(store, "sim")
    assert items["sim/0"].decision == "approved" and items["sim/0"].reviewer == oracle.ORACLE
    wrong = items["sim/1"]  # drafted the blue cube
    assert wrong.decision == "corrected"
    assert wrong.verdicts["object_identity"] == "fail"
    assert wrong.verdicts["hallucinated_events"] == "fail"
    assert wrong.final_steps == {"Step1": "Pick up the red cube.",
                                 "Step2": "Place it in the green zone."}
    # the real source is never touched, and the oracle refuses it outright
    import_drafts(store, env.root, "g1")
    with pytest.raises(oracle.OracleError, match="simulated"):
        oracle.review_source(store, "g1", "lerobot", env.dataset_dir)
    assert service.import_source(store, env.cfg, env.cfg.source("g1")).get("oracle") is None
    assert {it.status for it in store.queue(source="g1", status=None)} == {"pending"}
    assert all(it.reviewer != oracle.ORACLE for it in store.queue(source="g1", status=None))


def test_oracle_checks_each_dimension() -> None:
    v = oracle.check_draft("Grasp the bar, lift it, turn it 90 degrees clockwise, release it.",
                           "Grasp the bar, lift it, turn it 90 degrees counter-clockwise, put it"
                           " down and release it.")
    assert v["motion_direction"] == "fail" and v["object_identity"] == "pass"
    v = oracle.check_draft("Use the right arm to put the cube in the left zone.",
                           "Use the left arm to put the cube in the left zone.")
    assert v["actor_identity"] == "fail" and v["hallucinated_events"] == "fail"
    v = oracle.check_draft("Lift the block, then grasp it from above.",
                           "Approach the block from above, grasp its top and lift it.")
    assert v["temporal_order"] == "fail" and v["contact_region"] == "fail"


def test_propagation_uses_nearest_verified_representative():
    """Two representatives in one cluster: a member takes the nearest one that is verified,
    with the distance to *that* representative, and stays unlabelled beyond the maximum."""
    from finevla_pipeline.review.propagate import propagate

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
    out = propagate(rows, clusters, decided_episodes={"s/1"}, max_distance=1.0)
    assert [r["episode_id"] for r in out] == ["s/2"]
    assert out[0]["representative_episode_id"] == "s/1"
    assert out[0]["dtw_distance"] == 0.6  # distance to s/1, not to the nearer unverified s/0
    assert out[0]["provenance"] == "propagated"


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
