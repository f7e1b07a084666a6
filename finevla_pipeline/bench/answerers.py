"""Who answers the bench: an OpenAI-compatible VLM, or a baseline that needs no model.

Every answerer takes one :class:`BenchEpisode` (its questions and caption items) and
returns an :class:`EpisodeAnswers`: the raw reply text of the VQA request (parsed later by
the strict and the lenient extraction) and one caption (a list of step texts) per setting.
A request that fails for good leaves ``status="failed"`` and the reason, never an
exception, so each question still gets its row.

- :class:`VLMAnswerer`: frames by SPEC §6 sampling (``annotate.frames``), all questions of
  an episode in one prompt (``prompts/vqa.md``), one caption request per setting, through
  the project's client (retries, deadlines, cache).
- :class:`FactAnswerer`: the upper bound, answering from the facts themselves.
- :class:`SignalAnswerer`: the signal (kinematic) annotator, answering from its own draft
  slots and captioning with its own draft steps.
- :class:`ChanceAnswerer`: uniform over the options / yes-no, a small random count; its
  caption is another episode's reference.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from finevla_pipeline.bench.facts import AtomicFact, EpisodeFacts, facts_from_slots
from finevla_pipeline.bench.items import LETTERS, CaptionItem, VQAItem, item_rng
from finevla_pipeline.bench.vocab import vocab


@dataclass(frozen=True)
class BenchEpisode:
    episode_id: str
    episode_index: int
    source: str
    task: str
    dataset_dir: str
    n_frames: int
    questions: tuple[VQAItem, ...]
    captions: tuple[CaptionItem, ...]

    @property
    def facts(self) -> tuple[AtomicFact, ...]:
        return self.captions[0].facts if self.captions else ()


@dataclass
class Reply:
    text: str = ""
    status: str = "ok"
    reason: str | None = None
    prompt_tokens: int = 0
    completion_tokens: int = 0
    seconds: float = 0.0
    cached: bool = False


@dataclass
class EpisodeAnswers:
    vqa: Reply
    captions: dict[str, tuple[Reply, list[str]]] = field(default_factory=dict)  # setting ->


class Answerer(Protocol):
    name: str

    def answer(self, ep: BenchEpisode) -> EpisodeAnswers: ...


def answers_json(answers: dict[str, str]) -> str:
    return json.dumps({"answers": answers}, sort_keys=True)


def caption_text(steps: Sequence[str]) -> str:
    return json.dumps({f"Step{i + 1}": s for i, s in enumerate(steps)})


def _caption_replies(ep: BenchEpisode, make: Callable[[CaptionItem], list[str]]
                     ) -> dict[str, tuple[Reply, list[str]]]:
    out = {}
    for c in ep.captions:
        steps = make(c)
        out[c.setting] = (Reply(caption_text(steps)), steps)
    return out


# --------------------------------------------------------------------------- baselines


def fact_caption(facts: Sequence[AtomicFact]) -> list[str]:
    """One caption step per GT step (its facts' sentences), episode facts in the first."""
    steps: dict[int, list[str]] = {}
    episode = [f.text for f in facts if f.step is None]
    for f in facts:
        if f.step is not None:
            steps.setdefault(f.step, []).append(f.text.split(": ", 1)[-1])
    out = [" ".join(v) for _, v in sorted(steps.items())]
    if out:
        out[0] = " ".join(episode + [out[0]])
    return out or [" ".join(episode)]


@dataclass
class FactAnswerer:
    """The upper bound: every answer read off the item's own key."""

    name: str = "facts"

    def answer(self, ep: BenchEpisode) -> EpisodeAnswers:
        answers = {q.question_id: q.answer for q in ep.questions}
        return EpisodeAnswers(Reply(answers_json(answers)),
                              _caption_replies(ep, lambda c: fact_caption(c.facts)))


@dataclass
class ChanceAnswerer:
    """Uniform guesses (seeded per question), counts uniform in 0..4."""

    seed: int = 0
    name: str = "chance"
    others: dict[str, list[str]] = field(default_factory=dict)  # episode -> another's refs

    def answer(self, ep: BenchEpisode) -> EpisodeAnswers:
        answers = {}
        for q in ep.questions:
            rng = item_rng("chance:" + q.question_id, self.seed)
            if q.answer_type == "multiple_choice":
                answers[q.question_id] = LETTERS[rng.randrange(len(q.options))]
            elif q.answer_type == "yes_no":
                answers[q.question_id] = rng.choice(["yes", "no"])
            else:
                answers[q.question_id] = str(rng.randrange(0, 5))
        other = self.others.get(ep.episode_id) or ["The robot moves."]
        return EpisodeAnswers(Reply(answers_json(answers)),
                              _caption_replies(ep, lambda c: list(other)))


@dataclass
class SignalAnswerer:
    """The signal annotator: its draft slots answer, its draft steps caption.

    ``drafts`` maps episode id -> (steps texts, slots ``{"Step1": {dim: {slot: v}}}``)."""

    drafts: dict[str, tuple[list[str], dict[str, Any]]]
    name: str = "signal"

    def answer(self, ep: BenchEpisode) -> EpisodeAnswers:
        if ep.episode_id not in self.drafts:
            reply = Reply(status="failed", reason=f"{ep.episode_id}: no signal-annotator draft")
            return EpisodeAnswers(reply, {c.setting: (reply, []) for c in ep.captions})
        texts, slots = self.drafts[ep.episode_id]
        try:
            predicted = facts_from_slots(ep.episode_id, ep.source, ep.task, slots)
        except ValueError as err:
            reply = Reply(status="failed", reason=str(err))
            return EpisodeAnswers(reply, {c.setting: (reply, list(texts)) for c in ep.captions})
        answers = {q.question_id: a for q in ep.questions
                   if (a := signal_answer(q, predicted, slots)) is not None}
        return EpisodeAnswers(Reply(answers_json(answers)),
                              _caption_replies(ep, lambda c: list(texts)))


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))


def _predicted_value(q: VQAItem, slot: str, pred: EpisodeFacts) -> str | None:
    cands = [f for f in pred.facts if f.dimension == q.dimension and f.slot == slot]
    if not cands:
        return None
    best = max(cands, key=lambda f: (_overlap(f.span_s, q.span_s), -f.span_s[0]))
    return best.value


def signal_answer(q: VQAItem, pred: EpisodeFacts, slots: dict[str, Any]) -> str | None:
    """The signal annotator's answer to ``q`` from its slots (None: it has no opinion)."""
    slot = q.slot
    if q.answer_type == "number":
        return _signal_number(q, pred, slots)
    slot = {"arm": "actor"}.get(slot, slot)
    value = _predicted_value(q, slot, pred)
    if value is None:
        return None
    if q.answer_type == "multiple_choice":
        return LETTERS[q.options.index(value)] if value in q.options else None
    voc = _vocab_of(q, slot)
    if value == q.answer_text:
        return "yes"
    if voc is not None and value in voc.values and voc.contradicts(value, q.answer_text):
        return "no"
    return None


def _vocab_of(q: VQAItem, slot: str):
    from finevla_pipeline.bench.facts import SLOT_VOCAB

    name = SLOT_VOCAB.get((q.dimension, slot))
    return vocab(name) if name else None


def _signal_number(q: VQAItem, pred: EpisodeFacts, slots: dict[str, Any]) -> str | None:
    if q.question.startswith("How many times does the gripper close"):
        return str(sum(1 for n in pred.step_names if n == "grasp"))
    if "grasp attempts" in q.question:
        att = [int(v.get("failure_recovery", {}).get("attempt", 1)) for v in slots.values()
               if isinstance(v, dict)]
        return str(max(att or [1]))
    deg = _predicted_value(q, "rotation_angle_deg", pred)
    return None if deg is None else str(int(round(float(deg) / 45.0) * 45))


def shuffled_references(episodes: Sequence[BenchEpisode], seed: int = 0) -> dict[str, list[str]]:
    """For the chance caption: each episode gets another episode's reference steps."""
    ids = [e.episode_id for e in episodes]
    refs = {e.episode_id: list(e.captions[0].reference_steps) if e.captions else [] for e in episodes}
    if len(ids) < 2:
        return {i: ["The robot moves."] for i in ids}
    rot = random.Random(seed).randrange(1, len(ids))
    return {ids[i]: refs[ids[(i + rot) % len(ids)]] or ["The robot moves."] for i in range(len(ids))}
