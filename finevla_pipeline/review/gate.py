"""The facts gate of propagation, the review items of refused members, and the verified
table built with both.

:class:`SignalGate` runs the signal annotator (``annotate.kinematic``, its public functions)
on a member's and its representative's canonical frames and lets the representative's label
go to the member only when (a) their signal facts agree on every factor of
:data:`~.label_facts.FACTORS` and (b) every factor the label's words name agrees with the
member's signals (a factor the source's signals cannot show at all, e.g. the object's colour
on real data, is recorded as not observable). A refused member becomes a review item of its
own: its own signal draft is imported into the store (and, for a simulated source, reviewed
by the sim oracle at once).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.annotate.drafts import DraftContext, Job, draft_all
from finevla_pipeline.annotate.kinematic import annotate_signals, signals_from_frames
from finevla_pipeline.annotate.pipeline import privileged_objects
from finevla_pipeline.config import Config, FieldMap, SourceConfig
from finevla_pipeline.review.importer import import_drafts
from finevla_pipeline.review.label_facts import (
    FACTORS,
    Facts,
    disagreements,
    signal_facts,
    text_facts_of_label,
)
from finevla_pipeline.review.propagate import GateResult, verified_table
from finevla_pipeline.review.store import ReviewStore
from finevla_pipeline.storage import DataRoot, write_parquet


class SignalGate:
    """The facts gate over one source's canonical frames (read once, for the episodes
    asked about)."""

    def __init__(self, frames_path: Path, field_map: FieldMap,
                 objects: dict[str, dict[str, str]] | None = None):
        self.frames_path, self.field_map = Path(frames_path), field_map
        self.objects = objects or {}
        self._frames: dict[str, pl.DataFrame] = {}
        self._facts: dict[str, Facts | str] = {}

    def prefetch(self, episode_ids: set[str]) -> None:
        want = sorted(set(episode_ids) - set(self._frames))
        if not want or not self.frames_path.is_file():
            return
        df = pl.scan_parquet(self.frames_path).filter(pl.col("episode_id").is_in(want)) \
            .collect().sort("episode_id", "frame_index")
        for (eid,), g in df.group_by(["episode_id"], maintain_order=True):
            self._frames[str(eid)] = g

    def frames(self, eid: str) -> pl.DataFrame | None:
        self.prefetch({eid})
        return self._frames.get(eid)

    def facts(self, eid: str) -> Facts | str:
        """The episode's signal facts, or why there are none."""
        if eid not in self._facts:
            g = self.frames(eid)
            if g is None or g.height == 0:
                self._facts[eid] = f"no canonical frames for {eid} in {self.frames_path}"
            else:
                try:
                    sig = signals_from_frames(g, self.field_map, self.objects.get(eid))
                    self._facts[eid] = signal_facts(sig, annotate_signals(sig))
                except (ValueError, KeyError, IndexError) as err:
                    self._facts[eid] = f"signal annotator failed on {eid}: {err}"
        return self._facts[eid]

    def __call__(self, rep_row: dict[str, Any], member: str) -> GateResult:
        fm, fr = self.facts(member), self.facts(rep_row["episode_id"])
        if isinstance(fm, str) or isinstance(fr, str):
            return GateResult(False, fm if isinstance(fm, str) else str(fr))
        diff = disagreements(fm, fr)
        if diff:
            return GateResult(False, "signals differ from the representative's on "
                              + "; ".join(diff))
        label = text_facts_of_label(json.loads(rep_row["steps_json"] or "{}"))
        return judge_label(label, fm, fr)


def judge_label(label: Facts, member: Facts, rep: Facts) -> GateResult:
    """(b): every factor the label names against the member's signals."""
    seen, unseen, bad = [], [], []
    for f in FACTORS:
        named, mine = getattr(label, f), getattr(member, f)
        if f == "zone" and named not in ("left", "right"):
            named = None  # "the green zone" is no side the signals could contradict
        if mine is None and getattr(rep, f) is None:
            if named is not None:
                unseen.append(f)
            continue
        if named is None:
            seen.append(f"{f}={mine}")
            continue
        d = disagreements(Facts(**{f: named}), Facts(**{f: mine}), (f,))
        (bad if d else seen).append(d[0] if d else f"{f}={mine}")
    if bad:
        return GateResult(False, "the label names " + "; ".join(bad) + " (label vs member)")
    why = "facts agree: " + ", ".join(seen)
    return GateResult(True, why + (f"; not observable here: {', '.join(unseen)}"
                                   if unseen else ""))


# --------------------------------------------------------------------------- refused members


def member_drafts_path(root: DataRoot, source: str) -> Path:
    return root.drafts(source).with_name(f"{source}.members.parquet")


def queue_members(store: ReviewStore, root: DataRoot, src: SourceConfig, gate: SignalGate,
                  refused: list[dict[str, Any]]) -> dict[str, Any]:
    """Refused members become review items: their own signal drafts, imported."""
    jobs = []
    for r in refused:
        g = gate.frames(r["episode_id"])
        if g is None or g.height == 0:
            continue
        jobs.append(Job(r["episode_id"], int(g["episode_index"][0]), "", g,
                        dict(gate.objects.get(r["episode_id"], {}))))
    if not jobs:
        return {"queued": 0}
    df = draft_all(jobs, DraftContext(gate.field_map))
    path = write_parquet(df, member_drafts_path(root, src.name))
    rep = import_drafts(store, root, src.name, drafts_path=path)
    return {"queued": rep.inserted + rep.updated, "drafts": str(path),
            "failed_drafts": int((df["status"] != "ok").sum())}


def source_gate(cfg: Config, src: SourceConfig, dataset_dir: Path) -> SignalGate:
    root = DataRoot(cfg.root)
    objects = privileged_objects(dataset_dir, src.name) if src.format == "maniskill" else {}
    return SignalGate(root.canonical_frames(src.name), cfg.field_map(src), objects)


def gated_verified(store: ReviewStore, cfg: Config, src: SourceConfig, dataset_dir: Path,
                   review_members=None) -> tuple[pl.DataFrame, dict[str, Any]]:
    """The verified table; refused members are queued (and, when ``review_members`` is
    given, reviewed by it, e.g. the sim oracle) and the table rebuilt once."""
    root = DataRoot(cfg.root)
    gate = source_gate(cfg, src, dataset_dir)
    if root.clusters(src.name).is_file():  # one read of the frames the gate may need
        gate.prefetch(set(pl.read_parquet(root.clusters(src.name), columns=["episode_id"])
                          ["episode_id"].cast(pl.String).to_list()))
    info: dict[str, Any] = {}
    for attempt in (1, 2):
        approved = store.decided(src.name, "approved")
        decided = {it.episode_id for it in approved} | {
            it.episode_id for it in store.decided(src.name, "rejected")}
        df, refused = verified_table(approved, decided, root.clusters(src.name),
                                     src.propagate_max_distance, gate)
        if attempt == 2:  # after the member reviews: those still without a label
            info["refused_unreviewed"] = len(refused)
            break
        info.update(refused_members=len(refused),
                    refused_reasons=[f"{r['episode_id']}: {r['reason']}" for r in refused[:20]])
        if not refused:
            break
        info["member_items"] = queue_members(store, root, src, gate, refused)
        if review_members is None:
            break
        review_members()
    return df, info
