"""The review store: idempotent import, verdict rules, leases, optimistic versions, WAL."""

from __future__ import annotations

import datetime as dt
import json

import polars as pl
import pytest
from sqlalchemy import text

from finevla_pipeline.review.dimensions import DIMENSION_KEYS, VerdictError
from finevla_pipeline.review.importer import import_drafts
from finevla_pipeline.review.store import Item, ReviewStore
from finevla_pipeline.review.textdiff import edit_distance, normalize_steps
from finevla_pipeline.storage import write_parquet

ALL_PASS = {k: "pass" for k in DIMENSION_KEYS}


def _item(store: ReviewStore, eid: str) -> Item:
    return next(it for it in store.queue(status=None) if it.episode_id == eid)


def test_import_is_idempotent_and_keeps_verdicts(env) -> None:
    store = env.store()
    r1 = import_drafts(store, env.root, "g1")
    assert (r1.inserted, r1.skipped_failed) == (3, 1)  # the failed draft is not reviewable
    r2 = import_drafts(store, env.root, "g1")
    assert (r2.inserted, r2.updated, r2.unchanged) == (0, 0, 3)
    it0 = _item(store, "g1/0")
    assert it0.cluster_size == 3 and it0.is_representative and it0.cameras
    assert store.decide(it0.id, "alice", "approve", base_version=it0.version, steps=None,
                        verdicts=ALL_PASS).ok
    # a new draft for every episode: the decided one keeps its verdict, pending ones update
    drafts = pl.read_parquet(env.root.drafts("g1")).with_columns(
        pl.lit(json.dumps({"Step1": "A different draft."})).alias("steps_json"))
    write_parquet(drafts, env.root.drafts("g1"))
    r3 = import_drafts(store, env.root, "g1")
    assert (r3.inserted, r3.updated, r3.kept_verdict) == (0, 2, 1)
    assert len(store.queue(status=None)) == 3
    again = _item(store, "g1/0")
    assert again.status == "approved" and again.final_steps == it0.draft_steps
    assert _item(store, "g1/1").version == 2
    assert _item(store, "g1/1").draft_steps == {"Step1": "A different draft."}


def test_queue_orders_by_cluster_size(env) -> None:
    store = env.store()
    import_drafts(store, env.root, "g1")
    sizes = [it.cluster_size for it in store.queue()]
    assert sizes == sorted(sizes, reverse=True) and sizes[0] == 3


def test_verdict_rules(env) -> None:
    store = env.store()
    import_drafts(store, env.root, "g1")
    it = _item(store, "g1/0")
    with pytest.raises(VerdictError, match="no verdict for: hallucinated_events"):
        store.decide(it.id, "alice", "approve", base_version=1, steps=None,
                     verdicts={k: "pass" for k in DIMENSION_KEYS[:-1]})
    with pytest.raises(VerdictError, match="marked fail"):
        store.decide(it.id, "alice", "approve", base_version=1, steps=None,
                     verdicts={**ALL_PASS, "object_identity": "fail"})
    with pytest.raises(VerdictError, match="needs a note"):
        store.decide(it.id, "alice", "reject", base_version=1, steps=None, verdicts=ALL_PASS)
    with pytest.raises(VerdictError, match="unchanged"):
        store.decide(it.id, "alice", "correct", base_version=1,
                     steps=list(it.draft_steps.values()), verdicts=ALL_PASS)
    steps = list(it.draft_steps.values())
    steps[1] = "Grasp the red cube by its top face."
    res = store.decide(it.id, "alice", "approve", base_version=1, steps=steps,
                       verdicts={**ALL_PASS, "contact_region": "fail"})
    assert res.ok and res.item.decision == "corrected" and res.item.edit_distance == 4
    assert res.item.final_steps["Step2"] == "Grasp the red cube by its top face."


def test_edit_distance_and_normalize() -> None:
    a = {"Step1": "Grasp the cup.", "Step2": "Lift it."}
    assert edit_distance(a, a) == 0
    assert edit_distance(a, {"Step1": "Grasp the mug.", "Step2": "Lift it."}) == 1
    assert edit_distance(a, {"Step1": "Grasp the cup."}) == 3  # boundary + two words
    assert normalize_steps(["  x  y ", "", "z"]) == {"Step1": "x y", "Step2": "z"}
    assert list(normalize_steps({"Step10": "b", "Step2": "a"}).values()) == ["a", "b"]


def test_lease_expiry_and_version_conflict(env) -> None:
    store = env.store()
    import_drafts(store, env.root, "g1")
    it = _item(store, "g1/1")
    assert store.acquire_lease(it.id, "alice").ok
    held = store.acquire_lease(it.id, "bob")
    assert not held.ok and "leased by alice" in held.message
    res = store.decide(it.id, "bob", "approve", base_version=it.version, steps=None,
                       verdicts=ALL_PASS)
    assert not res.ok and res.outcome == "lease_held"
    with store.session() as s:  # alice's lease runs out
        s.get(Item, it.id).lease_expires = dt.datetime(2000, 1, 1)
        s.commit()
    assert store.acquire_lease(it.id, "bob").ok
    assert store.decide(it.id, "bob", "reject", base_version=it.version, steps=None,
                        verdicts=ALL_PASS, note="wrong cube colour").ok
    late = store.decide(it.id, "alice", "approve", base_version=it.version, steps=None,
                        verdicts=ALL_PASS)
    assert not late.ok and late.outcome == "conflict" and "rejected by bob" in late.message
    outcomes = [(r.reviewer, r.outcome) for r in store.reviews(it.id)]
    assert outcomes == [("bob", "lease_held"), ("bob", "accepted"), ("alice", "conflict")]
    assert store.item(it.id).status == "rejected"


def test_sqlite_is_wal_under_data_root(env) -> None:
    store = env.store()
    assert str(env.root.review_db) in str(store.engine.url)
    with store.engine.connect() as c:
        assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"


def test_import_never_overwrites_a_verdict_saved_while_it_runs(env, monkeypatch) -> None:
    """A reviewer approves g1/0 after the importer read the items but before it updates
    g1/0: the import must leave the decided item alone (conditional UPDATE)."""
    from finevla_pipeline.review import importer

    store = env.store()
    import_drafts(store, env.root, "g1")
    it0 = _item(store, "g1/0")
    drafts = pl.read_parquet(env.root.drafts("g1")).with_columns(
        pl.lit(json.dumps({"Step1": "A newer draft."})).alias("steps_json"))
    write_parquet(drafts, env.root.drafts("g1"))
    real = importer._item_fields
    raced = []

    def fields_then_decide(source, eid, *a, **k):
        out = real(source, eid, *a, **k)
        if eid == "g1/0" and not raced:  # the reviewer's save lands now, in its own session
            raced.append(store.decide(it0.id, "alice", "approve", base_version=it0.version,
                                      steps=None, verdicts=ALL_PASS).ok)
        return out

    monkeypatch.setattr(importer, "_item_fields", fields_then_decide)
    rep = import_drafts(store, env.root, "g1")
    assert raced == [True]
    assert (rep.kept_verdict, rep.updated) == (1, 2)
    after = _item(store, "g1/0")
    assert after.status == "approved" and after.version == it0.version + 1
    assert after.draft_steps == it0.draft_steps  # the approved draft, not the newer one
    assert after.final_steps == it0.draft_steps
    assert _item(store, "g1/1").draft_steps == {"Step1": "A newer draft."}
