"""Propagation gated on facts: a member within the DTW radius gets the representative's label
only when its own signals agree; otherwise it becomes a review item of its own. Label
accuracy against the sim ground truth, and the asset check that fails on a propagated label
the ground truth contradicts."""

from __future__ import annotations

import json

import dagster as dg
import polars as pl
from gt_scenes import scenes

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.review import review_queue, verified_annotations
from finevla_pipeline.review import oracle
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.importer import import_drafts
from finevla_pipeline.review.label_facts import (
    Facts,
    label_accuracy,
    text_facts_of_label,
    truth_facts,
)
from finevla_pipeline.storage import write_parquet
from finevla_policy.sim.recording import episode_truth

ALL_PASS = {k: "pass" for k in DIMENSION_KEYS}


def _clusters(root, source, dists=(0.0, 0.0, 0.5, 0.5)) -> None:
    eids = [f"{source}/{i}" for i in range(4)]
    write_parquet(pl.DataFrame({
        "episode_id": eids, "task": ["t"] * 4, "cluster": [0, 1, 0, 0],
        "cluster_size": [3, 1, 3, 3], "is_representative": [True, True, False, False],
        "dist_to_rep": list(dists)}), root.clusters(source))


def test_member_whose_arm_differs_is_refused_and_queued(env) -> None:
    _clusters(env.root, "g1")  # member 3 (the right arm moves) is as close as member 2
    store = env.store()
    import_drafts(store, env.root, "g1")
    rep = {it.episode_id: it for it in store.queue(source="g1")}["g1/0"]
    assert store.decide(rep.id, "alice", "approve", base_version=1, steps=None,
                        verdicts=ALL_PASS).ok
    df, info = review_pipeline.build_verified_report(store, env.cfg, env.cfg.source("g1"))
    assert df.filter(pl.col("provenance") == "propagated")["episode_id"].to_list() == ["g1/2"]
    assert info["refused_members"] == 1
    assert info["refused_reasons"][0].startswith("g1/3: signals differ")
    assert "arm: right vs left" in info["refused_reasons"][0]
    # the refused member is a review item now, with its own signal draft (the right arm)
    item = {it.episode_id: it for it in store.queue(source="g1")}["g1/3"]
    assert item.status == "pending" and not item.is_representative
    assert "right arm" in " ".join(item.draft_steps.values()).lower()
    assert review_pipeline.build_verified_report(store, env.cfg, env.cfg.source("g1"))[1][
        "member_items"]["queued"] == 0  # idempotent: the item exists already


def _sim_setup(env, detected: bool) -> None:
    """sim/0 (red target) is the representative of sim/2 (blue target); their arm signals
    are the same, so only the sim's record of what was lifted tells them apart."""
    sc = scenes()
    rows = []
    for i, name in enumerate(("colour_red", "colour_red", "colour_blue", "colour_red")):
        r = {**sc[name], "episode_index": i, "episode_id": f"sim/{i}"}
        target = json.loads(r["labels"])["target_object"]
        r["detected"] = json.dumps({"lifted_object": target} if detected else {})
        rows.append(r)
    pl.DataFrame(rows).write_parquet(env.root.raw_dataset_dir("sim") / oracle.GROUND_TRUTH_FILE)
    _clusters(env.root, "sim")
    t0 = oracle.truth_from_row(rows[0])
    steps = {f"Step{k + 1}": oracle.render_gt_step(g, t0) for k, g in enumerate(t0.steps)}
    slots = {f"Step{k + 1}": oracle.render_gt_slots(g, t0, k + 1)
             for k, g in enumerate(t0.steps)}
    write_parquet(pl.DataFrame({
        "episode_id": ["sim/0"], "episode_index": [0], "annotator": ["kinematic"],
        "steps_json": [json.dumps(steps)], "slots_json": [json.dumps(slots)],
        "status": ["ok"]}), env.root.drafts("sim"))


def _materialize(env):
    res = FineVLAResource(config_path=str(env.config_path))
    out = dg.materialize([review_queue, verified_annotations], partition_key="sim",
                         resources={"finevla": res})
    assert out.success
    return out


def test_check_fails_when_a_propagated_label_contradicts_the_ground_truth(
        env, dagster_home) -> None:
    _sim_setup(env, detected=False)  # the target is not observable: the gate lets it pass
    out = _materialize(env)
    df = pl.read_parquet(env.root.verified("sim"))
    # sim/3 (the right arm moves: refused by the gate) got its own review by the oracle
    assert df["provenance"].to_list() == ["verified", "propagated", "verified"]
    assert df["reviewer"][2] == oracle.ORACLE
    assert "not observable here: target" in df["propagation_reason"][1]
    mat = out.asset_materializations_for_node("verified_annotations")[0]
    acc = mat.metadata["label_accuracy"].value
    assert acc["verified"] == {"labels": 2, "matching": 2, "share": 1.0}
    assert acc["propagated"] == {"labels": 1, "matching": 0, "share": 0.0}
    (check,) = out.get_asset_check_evaluations()
    assert not check.passed
    assert check.metadata["contradicting_propagated"].value == 1
    assert "sim/2: target: red cube vs blue cube" in check.metadata["examples"].value[0]


def test_gate_refuses_the_other_target_and_the_oracle_reviews_the_member(
        env, dagster_home) -> None:
    _sim_setup(env, detected=True)  # the sim recorded which cube was lifted
    out = _materialize(env)
    df = pl.read_parquet(env.root.verified("sim"))
    by = {r["episode_id"]: r for r in df.iter_rows(named=True)}
    assert set(by) == {"sim/0", "sim/2", "sim/3"}
    assert by["sim/2"]["provenance"] == "verified" and by["sim/2"]["reviewer"] == oracle.ORACLE
    assert "blue cube" in by["sim/2"]["steps_json"]  # its own label, from its own truth
    gate = out.asset_materializations_for_node("verified_annotations")[0].metadata[
        "propagation_gate"].value
    assert "target: blue cube vs red cube" in gate["refused_reasons"][0]
    (check,) = out.get_asset_check_evaluations()
    assert check.passed


def test_label_facts_of_the_rendered_labels_match_their_truth() -> None:
    """Each scene's own rendered label names only true factors, and the label of one
    variant contradicts the truth of its paired variant on the factor they differ in."""
    pairs = {"colour_red": "colour_blue", "stack_red_on_blue": "stack_blue_on_red",
             "rotate_cw": "rotate_ccw", "arm_left": "arm_right", "retry_red": "colour_red"}
    sc = scenes()
    for name, other in pairs.items():
        t = oracle.truth_from_row(sc[name])
        label = [oracle.render_gt_step(g, t) for g in t.steps]
        own = {"episode_id": "sim/0", "episode_index": 0, "provenance": "verified",
               "steps_json": json.dumps({f"Step{k + 1}": s for k, s in enumerate(label)})}
        acc, _ = label_accuracy([own], {0: episode_truth(sc[name])})
        assert acc["verified"]["share"] == 1.0, (name, text_facts_of_label(label))
        acc, bad = label_accuracy([{**own, "provenance": "propagated"}],
                                  {0: episode_truth(sc[other])})
        assert acc["propagated"]["share"] == 0.0 and bad, (name, other)
    assert truth_facts(episode_truth(sc["approach_left"])).approach == "right"
    assert text_facts_of_label(["The arm approaches the block from its left side."]) == \
        Facts(target=None, approach="right", retry=False)
