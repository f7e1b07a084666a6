"""The sim oracle reviewer (reviewer ``sim-oracle``), for ``format: maniskill`` sources only.

The simulator knows what happened in each episode: ``ground_truth.parquet`` in the sim
dataset directory (``finevla_policy.sim.recording.ground_truth_row``) gives every episode's
variant and its FG instruction (``fg_instruction``; its ``steps`` column holds structured step
records, not texts, so the oracle's ground-truth steps are the instruction's clauses, or a
``steps_json`` text column where one exists). The oracle checks each pending draft of
the sim source against it on the seven dimensions, from the facts both texts state (colours
and objects, acting arm, contact/approach region, rotation direction, end state, order of the
primitives), and then approves the draft as written or corrects it to the ground-truth steps.
It refuses any source that is not simulated, so it never touches real-data verdicts.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.review.dimensions import DIMENSION_KEYS, VerdictError
from finevla_pipeline.review.security import ensure_bot
from finevla_pipeline.review.store import Item, ReviewStore

ORACLE = "sim-oracle"
GROUND_TRUTH_FILE = "ground_truth.parquet"
_TEXT_COLS = ("fg_instruction", "instruction", "fg_text")
_STEPS_COLS = ("steps_json", "gt_steps_json", "fg_steps_json")

COLOURS = ("red", "blue", "green", "yellow", "white", "black", "orange", "purple")
OBJECTS = ("cube", "block", "bar", "zone", "tip", "drawer", "cup", "bottle")
CONTACT = ("top", "above", "side", "middle", "tip", "handle", "edge")
_PRIMS = (("grasp", r"\b(grasp|grab|pick(?:s|ed)? up|pick)\w*"), ("lift", r"\b(lift|rais)\w*"),
          ("rotate", r"\b(turn|rotat)\w*"), ("place", r"\b(put|place|stack|set)\w*"),
          ("release", r"\b(release|let go|open(?:s|ed)? the gripper)\w*"))
_END_STATE = ("zone", "stack", "release", "down", "lift")


class OracleError(ValueError):
    pass


def _words(text: str) -> set[str]:
    return set(re.findall(r"[a-z]+", text.lower()))


def _arms(text: str) -> set[str]:
    return set(re.findall(r"\b(left|right) (?:arm|hand|gripper)", text.lower()))


def _rotation(text: str) -> set[str]:
    t = text.lower()
    ccw = re.findall(r"counter[- ]?clockwise|anti[- ]?clockwise", t)
    rest = re.sub(r"counter[- ]?clockwise|anti[- ]?clockwise", " ", t)
    return ({"ccw"} if ccw else set()) | ({"cw"} if re.search(r"\bclockwise", rest) else set())


def _primitive_order(text: str) -> list[str]:
    hits = []
    for name, pat in _PRIMS:
        m = re.search(pat, text.lower())
        if m:
            hits.append((m.start(), name))
    return [n for _, n in sorted(hits)]


def check_draft(draft: str, truth: str) -> dict[str, str]:
    """Per-dimension verdicts of a draft text against the ground-truth text."""
    dw, tw = _words(draft), _words(truth)
    dc, tc = dw & set(COLOURS), tw & set(COLOURS)
    do, to = dw & set(OBJECTS), tw & set(OBJECTS)
    v: dict[str, str] = {}
    v["object_identity"] = "pass" if tc <= dc <= tc else "fail"
    ta, da = _arms(truth), _arms(draft)
    v["actor_identity"] = "na" if not ta and not da else ("pass" if ta == da else "fail")
    tcon = tw & set(CONTACT)
    v["contact_region"] = "na" if not tcon else ("pass" if tcon <= dw else "fail")
    tr, dr = _rotation(truth), _rotation(draft)
    v["motion_direction"] = "na" if not tr and not dr else ("pass" if tr == dr else "fail")
    tend = tw & set(_END_STATE)
    v["state_transition"] = "na" if not tend else ("pass" if tend <= dw else "fail")
    tp, dp = _primitive_order(truth), _primitive_order(draft)
    common = [p for p in dp if p in tp]
    v["temporal_order"] = "pass" if common == [p for p in tp if p in common] else "fail"
    extra = (dc - tc) | (do - to - {"tip"}) | (da - ta) | (dr - tr)
    v["hallucinated_events"] = "fail" if extra else "pass"
    return {k: v[k] for k in DIMENSION_KEYS}


def truth_steps(text: str) -> list[str]:
    """Split an FG instruction into steps at commas and 'and' (the sim's instruction style)."""
    parts = re.split(r",\s*(?:and\s+)?|\s+and\s+(?=[a-z]+\b)", text.strip().rstrip("."))
    return [p[0].upper() + p[1:] + "." for p in (x.strip() for x in parts) if p]


@dataclass
class GroundTruth:
    by_episode: dict[int, dict[str, Any]]

    @classmethod
    def load(cls, dataset_dir: Path) -> GroundTruth:
        path = Path(dataset_dir) / GROUND_TRUTH_FILE
        if not path.is_file():
            raise OracleError(f"{path}: no sim ground truth (written by finevla_policy.sim)")
        df = pl.read_parquet(path)
        if "episode_index" not in df.columns:
            raise OracleError(f"{path}: needs an episode_index column, has {df.columns}")
        return cls({int(r["episode_index"]): r for r in df.iter_rows(named=True)})

    def steps(self, episode_index: int) -> list[str] | None:
        r = self.by_episode.get(episode_index)
        if r is None:
            return None
        for c in _STEPS_COLS:
            if r.get(c):
                obj = json.loads(r[c]) if isinstance(r[c], str) else r[c]
                return list(obj.values()) if isinstance(obj, dict) else list(obj)
        for c in _TEXT_COLS:
            if r.get(c):
                return truth_steps(str(r[c]))
        return None


@dataclass
class OracleReport:
    approved: int = 0
    corrected: int = 0
    no_truth: int = 0
    refused: int = 0
    failed_dims: dict[str, int] = field(default_factory=dict)


def review_source(store: ReviewStore, source: str, source_format: str,
                  dataset_dir: Path) -> OracleReport:
    """Approve or correct every pending draft of a simulated source."""
    if source_format != "maniskill":
        raise OracleError(f"source {source!r} has format {source_format!r}: the sim oracle "
                          "reviews simulated (format: maniskill) sources only")
    gt = GroundTruth.load(dataset_dir)
    ensure_bot(store, ORACLE)
    rep = OracleReport()
    for it in store.queue(source=source, status="pending", limit=10**6):
        _review_one(store, it, gt, rep)
    return rep


def _review_one(store: ReviewStore, it: Item, gt: GroundTruth, rep: OracleReport) -> None:
    truth = gt.steps(it.episode_index)
    if not truth:
        rep.no_truth += 1
        return
    lease = store.acquire_lease(it.id, ORACLE)
    if not lease.ok or lease.item is None:
        rep.refused += 1
        return
    draft_text = " ".join(it.draft_steps.values())
    verdicts = check_draft(draft_text, " ".join(truth))
    fails = [k for k, v in verdicts.items() if v == "fail"]
    for k in fails:
        rep.failed_dims[k] = rep.failed_dims.get(k, 0) + 1
    try:
        res = _decide(store, it, lease.item.version, truth, verdicts, fails)
    except VerdictError:
        store.release_lease(it.id, ORACLE)
        rep.refused += 1
        return
    if res.ok:
        setattr(rep, "corrected" if fails else "approved",
                getattr(rep, "corrected" if fails else "approved") + 1)
    else:
        rep.refused += 1


def _decide(store: ReviewStore, it: Item, version: int, truth: list[str],
            verdicts: dict[str, str], fails: list[str]) -> Any:
    if fails:
        return store.decide(it.id, ORACLE, "correct", base_version=version,
                            steps=truth, verdicts=verdicts,
                            note=f"sim ground truth differs on: {', '.join(fails)}")
    return store.decide(it.id, ORACLE, "approve", base_version=version, steps=None,
                        verdicts=verdicts, note="matches sim ground truth")
