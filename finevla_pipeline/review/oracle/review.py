"""The oracle as a reviewer in the store: approve or correct every pending sim draft."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from finevla_pipeline.annotate.schema import count_words
from finevla_pipeline.review.dimensions import VerdictError
from finevla_pipeline.review.oracle.common import ORACLE, ORACLE_VERSION, OracleError
from finevla_pipeline.review.oracle.correction import Correction, correct
from finevla_pipeline.review.oracle.findings import Judgement
from finevla_pipeline.review.oracle.judge import judge
from finevla_pipeline.review.oracle.truth import GroundTruth, Truth
from finevla_pipeline.review.security import ensure_bot
from finevla_pipeline.review.store import Item, ReviewStore

__all__ = ["OracleReport", "reopen_stale", "review_draft", "review_source"]


@dataclass
class OracleReport:
    approved: int = 0
    corrected: int = 0
    reopened: int = 0  # own decisions of another oracle version, reviewed again
    no_truth: int = 0
    refused: int = 0
    failed_dims: dict[str, int] = field(default_factory=dict)
    draft_steps: int = 0
    draft_words: int = 0
    final_steps: int = 0
    final_words: int = 0
    steps_kept: int = 0
    steps_rewritten: int = 0
    steps_dropped: int = 0
    steps_inserted: int = 0

    @property
    def words_per_step_before(self) -> float:
        return self.draft_words / self.draft_steps if self.draft_steps else 0.0

    @property
    def words_per_step_after(self) -> float:
        return self.final_words / self.final_steps if self.final_steps else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "words_per_step_before": round(self.words_per_step_before, 1),
                "words_per_step_after": round(self.words_per_step_after, 1)}


def review_source(store: ReviewStore, source: str, source_format: str,
                  dataset_dir: Path) -> OracleReport:
    """Approve or correct every pending draft of a simulated source."""
    if source_format != "maniskill":
        raise OracleError(f"source {source!r} has format {source_format!r}: the sim oracle "
                          "reviews simulated (format: maniskill) sources only")
    gt = GroundTruth.load(dataset_dir)
    ensure_bot(store, ORACLE)
    rep = OracleReport(reopened=reopen_stale(store, source))
    for it in store.queue(source=source, status="pending", limit=10**6):
        _review_one(store, it, gt, rep)
    return rep


def reopen_stale(store: ReviewStore, source: str, version: str | None = None) -> int:
    """Reopen the oracle's own decisions on ``source`` made by another oracle version (or
    recorded without one), so they are reviewed again; people's decisions stay as they are
    (``ReviewStore.reopen`` only reopens the named reviewer's). How many were reopened."""
    version = version or ORACLE_VERSION
    n = 0
    for status in ("approved", "rejected"):
        for it in store.decided(source, status):
            if it.reviewer != ORACLE or it.reviewer_version == version:
                continue
            n += store.reopen(it.id, ORACLE, base_version=it.version,
                              reason=f"sim oracle {version} re-reviews the decision of "
                                     f"oracle version {it.reviewer_version or 'unrecorded'}")
    return n


def review_draft(steps: dict[str, str], slots: dict[str, Any] | None, truth: Truth
                 ) -> tuple[Judgement, Correction | None]:
    """The oracle's verdict on one draft: the judgement, and the correction if one is due."""
    j = judge(steps, slots, truth)
    return j, (correct(j) if j.failed else None)


def _review_one(store: ReviewStore, it: Item, gt: GroundTruth, rep: OracleReport) -> None:
    truth = gt.truth(it.episode_index)
    if truth is None:
        rep.no_truth += 1
        return
    lease = store.acquire_lease(it.id, ORACLE)
    if not lease.ok or lease.item is None:
        rep.refused += 1
        return
    slots = json.loads(it.draft_slots_json) if it.draft_slots_json else None
    j, corr = review_draft(it.draft_steps, slots, truth)
    for k in j.failed:
        rep.failed_dims[k] = rep.failed_dims.get(k, 0) + 1
    try:
        if corr is not None:
            res = store.decide(it.id, ORACLE, "correct", base_version=lease.item.version,
                               steps=corr.steps, verdicts=j.verdicts,
                               note="sim ground truth differs on: " + ", ".join(j.failed)
                               + ". " + "; ".join(corr.notes), reviewer_version=ORACLE_VERSION)
        else:
            res = store.decide(it.id, ORACLE, "approve", base_version=lease.item.version,
                               steps=None, verdicts=j.verdicts,
                               note="matches the sim ground truth on every dimension",
                               reviewer_version=ORACLE_VERSION)
    except VerdictError:
        store.release_lease(it.id, ORACLE)
        rep.refused += 1
        return
    if not res.ok:
        rep.refused += 1
        return
    draft = list(it.draft_steps.values())
    final = corr.steps if corr is not None else draft
    rep.draft_steps += len(draft)
    rep.draft_words += sum(count_words(t) for t in draft)
    rep.final_steps += len(final)
    rep.final_words += sum(count_words(t) for t in final)
    if corr is None:
        rep.approved += 1
        rep.steps_kept += len(draft)
    else:
        rep.corrected += 1
        rep.steps_kept += sum(1 for t in final if t in draft)
        rep.steps_rewritten += sum(n.startswith("rewrote") for n in corr.notes)
        rep.steps_dropped += sum(n.startswith("dropped") for n in corr.notes)
        rep.steps_inserted += sum(n.startswith("inserted") for n in corr.notes)
