"""The sim oracle re-reviews its own decisions when its version changes, never a person's.

Every oracle decision records ``reviewer_version`` (``oracle.ORACLE_VERSION``). On the next
import of a simulated source, the oracle's decisions made under another version (or under
none: a store from before the field) are reopened, get the current draft and are reviewed
again; decisions by people keep their record and version.
"""

from __future__ import annotations

import json
import sqlite3

import polars as pl
import pytest
from test_review_oracle import SIDE, gt_row

from finevla_pipeline.review import oracle
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.review.dimensions import DIMENSION_KEYS
from finevla_pipeline.review.importer import import_drafts
from finevla_pipeline.review.oracle import review as oracle_review
from finevla_pipeline.review.store import ReviewStore
from finevla_pipeline.storage import write_parquet

# the conftest drafts' spans are [0.6 k, 0.6 k + 0.6] s: a short pick-and-place in 2 s
SPEC = [("approach", 0, 6, dict(dirs="down", extent=0.1, approach="from above")),  # noqa: C408
        ("grasp", 6, 12, dict(grip="closing", contact=SIDE, held=True)),  # noqa: C408
        ("lift", 12, 14, dict(dirs="up", extent=0.05, grip="closed", held=True,  # noqa: C408
                              relation="lifted in the air")),
        ("transport", 14, 17, dict(dirs="backward (toward the robot)", extent=0.1,  # noqa: C408
                                   grip="closed", held=True, relation="lifted in the air")),
        ("lower", 17, 19, dict(dirs="down", extent=0.05, grip="closed", held=True,  # noqa: C408
                               relation="inside the green zone")),
        ("release", 19, 20, dict(grip="opening", relation="inside the green zone"))]  # noqa: C408


@pytest.fixture
def sim_env(env):
    rows = [gt_row(spec=SPEC, episode_index=i) for i in range(4)]
    pl.DataFrame(rows).write_parquet(env.root.raw_dataset_dir("sim") / oracle.GROUND_TRUTH_FILE)
    return env


def _items(store: ReviewStore) -> dict:
    return {it.episode_id: it for it in store.queue(source="sim", status=None)}


def _human_correction(store: ReviewStore, eid: str) -> None:
    it = _items(store)[eid]
    res = store.decide(it.id, "alice", "correct", base_version=it.version,
                       steps=["Reach the red cube and grasp it.", "Lift it."],
                       verdicts=dict.fromkeys(DIMENSION_KEYS, "pass"), note="")
    assert res.ok


def test_oracle_decisions_record_its_version_and_a_rerun_changes_nothing(sim_env) -> None:
    store = sim_env.store()
    review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    items = _items(store)
    decided = [it for it in items.values() if it.status != "pending"]
    assert len(decided) == 3
    assert {it.reviewer_version for it in decided} == {oracle.ORACLE_VERSION}
    again = review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    assert again["oracle"]["reopened"] == 0
    assert {e: it.version for e, it in _items(store).items()} == \
        {e: it.version for e, it in items.items()}


def test_a_new_oracle_version_re_reviews_its_own_items_not_a_persons(sim_env, monkeypatch
                                                                     ) -> None:
    store = sim_env.store()
    import_drafts(store, sim_env.root, "sim")
    _human_correction(store, "sim/2")
    review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    before = _items(store)
    assert before["sim/1"].decision == "corrected"  # drafted the blue cube
    assert before["sim/2"].reviewer == "alice" and before["sim/2"].reviewer_version is None
    # the drafts change (sim/1 now right), and so does the oracle
    drafts_path = sim_env.root.drafts("sim")
    drafts = pl.read_parquet(drafts_path)
    fixed = drafts["steps_json"][0]
    write_parquet(drafts.with_columns(
        pl.when(pl.col("episode_id") == "sim/1").then(pl.lit(fixed))
        .otherwise(pl.col("steps_json")).alias("steps_json")), drafts_path)
    monkeypatch.setattr(oracle_review, "ORACLE_VERSION", "next")
    report = review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    assert report["oracle"]["reopened"] == 2
    after = _items(store)
    for eid in ("sim/0", "sim/1"):
        assert after[eid].reviewer == oracle.ORACLE and after[eid].reviewer_version == "next"
    assert after["sim/0"].version == before["sim/0"].version + 2  # reopened, decided again
    assert after["sim/1"].version == before["sim/1"].version + 3  # + its new draft imported
    # reviewed again on the current draft: now right as written
    assert after["sim/1"].decision == "approved"
    assert after["sim/1"].draft_steps == json.loads(fixed)
    # the person's decision is untouched
    for attr in ("version", "decision", "reviewer", "final_steps_json", "decided_at"):
        assert getattr(after["sim/2"], attr) == getattr(before["sim/2"], attr)
    # nothing lost: both oracle verdicts on sim/1 stay in the history, the reopen is audited
    assert [r.decision for r in store.reviews(after["sim/1"].id)] == ["corrected", "approved"]
    reopens = [a for a in store.audit_entries(source="sim") if a.action == "reopen"]
    assert len(reopens) == 2 and all(a.actor == oracle.ORACLE for a in reopens)


def test_reopen_leaves_other_reviewers_and_stale_versions_alone(sim_env) -> None:
    store = sim_env.store()
    import_drafts(store, sim_env.root, "sim")
    _human_correction(store, "sim/2")
    it = _items(store)["sim/2"]
    assert not store.reopen(it.id, oracle.ORACLE, base_version=it.version, reason="test")
    assert not store.reopen(it.id, "alice", base_version=it.version - 1, reason="stale")
    assert _items(store)["sim/2"].status == "approved"


def test_a_store_from_before_the_version_field_is_upgraded_and_re_reviewed(sim_env) -> None:
    store = sim_env.store()
    review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    store.dispose()
    db = sim_env.root.review_db
    with sqlite3.connect(db) as con:  # the schema and rows an older store has
        con.execute("ALTER TABLE items DROP COLUMN reviewer_version")
        con.execute("ALTER TABLE reviews DROP COLUMN reviewer_version")
    store = sim_env.store()  # adds the columns back (NULL: no version recorded)
    assert {it.reviewer_version for it in _items(store).values()} == {None}
    report = review_pipeline.import_source(store, sim_env.cfg, sim_env.cfg.source("sim"))
    assert report["oracle"]["reopened"] == 3
    decided = [it for it in _items(store).values() if it.status != "pending"]
    assert {it.reviewer_version for it in decided} == {oracle.ORACLE_VERSION}
