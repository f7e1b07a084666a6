"""Benchmark items from atomic facts: VQA questions and caption items, and their JSONL form.

One fact gives one question. Its answer type follows from the fact:

- ``number`` facts (attempt count, rotation angle to the nearest 45 deg, gripper closings)
  give ``number`` questions;
- a fact whose vocabulary (or distractor pool) yields at least three values that contradict
  the answer gives a ``multiple_choice`` question with 4-8 options (answer + distractors,
  the scene's other objects/arms/directions first), shuffled with a seed derived from the
  question id, so the order is stable per id and differs across ids;
- otherwise a ``yes_no`` question whose statement holds the true value or, by a coin seeded
  the same way, a contradicting one.

Questions name times ("between 1.2 s and 2.0 s") and "the object", never the answer.
"""

from __future__ import annotations

import hashlib
import json
import random
import re
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from finevla_pipeline.bench.facts import AtomicFact, EpisodeFacts
from finevla_pipeline.bench.vocab import OPPOSITE, vocab
from finevla_pipeline.storage import atomic_path

AnswerType = Literal["multiple_choice", "yes_no", "number"]
LETTERS = "ABCDEFGH"
MIN_OPTIONS, MAX_OPTIONS = 4, 8
FORMAT_VERSION = 1
CONTACT_REGIONS = ("side faces, near the top", "side faces, middle height",
                   "side faces, middle of the bar", "the top face", "one end of the object",
                   "the bottom edge")
# (dimension, slot) -> (wh-question, yes/no question with {v}); {when} is a time phrase
TEMPLATES: dict[tuple[str, str], tuple[str, str]] = {
    ("action_sequence", "primitive"): ("What does the robot do {when}?",
                                       "Does the robot {v} {when}?"),
    ("action_sequence", "gripper_state"): ("What is the gripper's state {when}?",
                                           "Is the gripper {v} {when}?"),
    ("active_actor", "arm"): ("Which arm acts {when}?", "Is it the {v} that acts {when}?"),
    ("active_actor", "end_effector"): ("What kind of end effector does the robot use?",
                                       "Does the robot use a {v}?"),
    ("active_actor", "actor"): ("Which arm acts {when}?", "Is it the {v} that acts {when}?"),
    ("target_object", "colour"): ("What colour is the object the robot manipulates?",
                                  "Is the object the robot manipulates {v}?"),
    ("target_object", "category"): ("What kind of object does the robot manipulate?",
                                    "Is the manipulated object a {v}?"),
    ("target_object", "spatial_reference"): (
        "Where is the manipulated object relative to the other object at the start?",
        "At the start, is the manipulated object {v}?"),
    ("initial_configuration", "relation"): ("Where is the manipulated object at the start?",
                                            "At the start, is the manipulated object {v}?"),
    ("initial_configuration", "pose"): ("What is the manipulated object's pose at the start?",
                                        "At the start, is the manipulated object {v}?"),
    ("final_configuration", "relation"): ("Where is the manipulated object at the end?",
                                          "At the end, is the manipulated object {v}?"),
    ("final_configuration", "pose"): ("What is the manipulated object's pose at the end?",
                                      "At the end, is the manipulated object {v}?"),
    ("final_configuration", "attachment"): ("Is the manipulated object held or free at the end?",
                                            "At the end, is the manipulated object {v}?"),
    ("contact_approach", "approach_direction"): (
        "From which direction does the gripper approach the object {when}?",
        "Does the gripper approach the object {v} {when}?"),
    ("contact_approach", "contact_region"): (("Where on the object does the gripper make contact "
                                             "{when}?"), "Does the gripper contact the {v} {when}?"),
    ("trajectory_orientation", "translation_direction"): (
        "In which direction does the gripper move {when}?", "Does the gripper move {v} {when}?"),
    ("trajectory_orientation", "rotation_direction"): (
        "Which way does the gripper rotate {when}, seen from above?",
        "Seen from above, does the gripper rotate {v} {when}?"),
    ("trajectory_orientation", "rotation_angle_deg"): (
        ("By how many degrees does the gripper rotate {when}, rounded to a multiple of "
        "forty-five?"), ""),
    ("object_interaction", "effect"): ("What happens to the {obj} during the episode?",
                                       "Is the {obj} {v} during the episode?"),
    ("failure_recovery", "failure_type"): ("What goes wrong {when}?",
                                           "Is the outcome {when} best described as '{v}'?"),
    ("failure_recovery", "attempt_count"): ("How many grasp attempts does the robot make?", ""),
    ("action_sequence", "grasp_count"): ("How many times does the gripper close on the object?",
                                         ""),
    ("body_motion", "base"): ("Is the robot's base static or moving?",
                              "Is the robot's base {v} during the episode?"),
    ("body_motion", "camera"): ("Is the camera static or moving?",
                                "Is the camera {v} during the episode?"),
}


@dataclass(frozen=True)
class VQAItem:
    question_id: str
    episode_id: str
    source: str
    dimension: str
    slot: str
    answer_type: AnswerType
    question: str
    options: tuple[str, ...]  # multiple_choice only, in shown order (A, B, ...)
    answer: str  # option letter, "yes"/"no", or an integer as text
    answer_text: str  # the value behind the answer
    fact_id: str
    evidence: str
    span_s: tuple[float, float]
    video: dict[str, Any] = field(default_factory=dict)  # dataset, episode_index, frames, fps

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["options"], d["span_s"] = list(self.options), list(self.span_s)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VQAItem:
        return cls(**{**d, "options": tuple(d["options"]), "span_s": tuple(d["span_s"])})

    def option_block(self) -> str:
        return " ".join(f"({LETTERS[i]}) {o}" for i, o in enumerate(self.options))


@dataclass(frozen=True)
class CaptionItem:
    item_id: str
    episode_id: str
    source: str
    setting: Literal["easy", "hard"]
    instruction: str | None  # the task instruction (easy) or None (hard: video only)
    facts: tuple[AtomicFact, ...]
    reference_steps: tuple[str, ...]  # the verified step texts (for the text metrics)
    span_s: tuple[float, float]
    video: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"item_id": self.item_id, "episode_id": self.episode_id, "source": self.source,
                "setting": self.setting, "instruction": self.instruction,
                "facts": [f.to_dict() for f in self.facts],
                "reference_steps": list(self.reference_steps), "span_s": list(self.span_s),
                "video": dict(self.video)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CaptionItem:
        return cls(d["item_id"], d["episode_id"], d["source"], d["setting"], d["instruction"],
                   tuple(AtomicFact.from_dict(f) for f in d["facts"]),
                   tuple(d["reference_steps"]), tuple(d["span_s"]), dict(d.get("video") or {}))


def item_rng(question_id: str, seed: int = 0) -> random.Random:
    """The RNG of one question: seeded by a hash of the bench seed and the question id."""
    digest = hashlib.sha256(f"{seed}:{question_id}".encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "big"))


def _when(f: AtomicFact) -> str:
    if f.step is None:
        return "during the episode"
    return f"between {f.span_s[0]:.1f} s and {f.span_s[1]:.1f} s"


def direction_distractors(value: str) -> list[str]:
    """Other direction phrases: the answer with axes flipped first, then single directions."""
    toks = value.split(" and ")
    out: list[str] = []
    for mask in range(1, 2 ** len(toks)):
        out.append(" and ".join(OPPOSITE[t] if mask >> i & 1 else t for i, t in enumerate(toks)))
    out += [d for d in OPPOSITE if d not in toks]
    return [o for o in dict.fromkeys(out) if o != value]


def spatial_distractors(value: str) -> list[str]:
    for side in ("left", "right"):
        if value.startswith(f"to the {side} of "):
            ref = value.removeprefix(f"to the {side} of ")
            return [f"to the {OPPOSITE[side]} of {ref}", f"in front of {ref}", f"behind {ref}"]
    return []


def distractor_pool(f: AtomicFact, scene: tuple[str, ...], target: str) -> list[str]:
    """Values that contradict ``f.value``, scene-related ones first."""
    if f.vocab == "direction":
        return direction_distractors(f.value)
    if f.slot == "spatial_reference":
        return spatial_distractors(f.value)
    if f.slot == "contact_region":
        return [c for c in CONTACT_REGIONS if c != f.value]
    if not f.vocab or f.vocab == "number":
        return []
    voc = vocab(f.vocab)
    pool = [v for v in voc.values if voc.contradicts(v, f.value)]
    if f.vocab == "relation":  # never "on top of" the object itself
        pool = [v for v in pool if not v.endswith(target)]
    first = [v for v in pool if any(v in s or s.endswith(v) for s in scene)]
    return first + [v for v in pool if v not in first]


def _mc(qid: str, f: AtomicFact, question: str, pool: list[str], seed: int
        ) -> tuple[tuple[str, ...], str]:
    """Options: the answer, the first pool entries (scene/flips), the rest drawn at random."""
    rng = item_rng(qid, seed)
    n = min(MAX_OPTIONS, max(MIN_OPTIONS, min(len(pool) + 1, 5)))
    keep = 1 if f.vocab in ("direction", "colour", "category") or f.slot == "spatial_reference" \
        else 0
    rest = pool[keep:]
    rng.shuffle(rest)
    opts = [f.value] + (pool[:keep] + rest)[: n - 1]
    rng.shuffle(opts)
    return tuple(opts), LETTERS[opts.index(f.value)]


def make_question(qid: str, f: AtomicFact, ep: EpisodeFacts, seed: int = 0,
                  target: str = "", video: dict[str, Any] | None = None) -> VQAItem | None:
    """The question of one fact (None when no template covers its slot)."""
    tpl = TEMPLATES.get((f.dimension, f.slot))
    if tpl is None:
        return None
    wh, yn = tpl
    fill = {"when": _when(f), "obj": _obj_of(f)}
    base = {"question_id": qid, "episode_id": f.episode_id, "source": ep.source,
                "dimension": f.dimension, "slot": f.slot, "fact_id": f.fact_id, "evidence": f.evidence,
                "span_s": f.span_s, "video": dict(video or {})}
    if f.vocab == "number":
        return VQAItem(**base, answer_type="number", question=wh.format(**fill), options=(),
                       answer=str(int(float(f.value))), answer_text=f.value)
    pool = distractor_pool(f, ep.objects, target)
    if len(pool) >= MIN_OPTIONS - 1:
        q = wh.format(**fill)
        opts, letter = _mc(qid, f, q, pool, seed)
        return VQAItem(**base, answer_type="multiple_choice", question=q, options=opts,
                       answer=letter, answer_text=f.value)
    if not yn:
        return None
    rng = item_rng(qid, seed)
    truth = not pool or rng.random() < 0.5
    shown = f.value if truth else rng.choice(pool)
    return VQAItem(**base, answer_type="yes_no", question=yn.format(v=shown, **fill), options=(),
                   answer="yes" if truth else "no", answer_text=shown)


def _obj_of(f: AtomicFact) -> str:
    # "The blue cube is untouched during the episode." -> "blue cube"
    return f.text.removeprefix("The ").split(" is ")[0] if f.slot == "effect" else "object"


def grasp_count_fact(ep: EpisodeFacts) -> AtomicFact | None:
    n = sum(1 for s in ep.step_names if s == "grasp")
    if not ep.step_names:
        return None
    return AtomicFact(f"{ep.episode_id}#fgrasps", ep.episode_id, "action_sequence", "grasp_count",
                      str(n), "number", f"The gripper closes on the object {n} times.", None,
                      (0.0, ep.duration_s), "action_sequence.primitive of every step (grasps counted)")


def vqa_items(ep: EpisodeFacts, seed: int = 0, target: str = "",
              video: dict[str, Any] | None = None) -> list[VQAItem]:
    """Every question of one episode, ids ``<episode_id>#q01``, ... in fact order."""
    facts = list(ep.facts)
    extra = grasp_count_fact(ep)
    if extra is not None:
        facts.append(extra)
    out: list[VQAItem] = []
    for f in facts:
        item = make_question(f"{ep.episode_id}#q{len(out) + 1:02d}", f, ep, seed, target, video)
        if item is not None:
            out.append(item)
    return out


def caption_items(ep: EpisodeFacts, reference_steps: Iterable[str],
                  video: dict[str, Any] | None = None) -> list[CaptionItem]:
    refs = tuple(reference_steps)
    span = (0.0, ep.duration_s)
    return [CaptionItem(f"{ep.episode_id}#cap-{s}", ep.episode_id, ep.source, s,  # type: ignore[arg-type]
                        ep.task if s == "easy" else None, ep.facts, refs, span, dict(video or {}))
            for s in ("easy", "hard")]


def item_problems(items: Iterable[VQAItem]) -> list[str]:
    """What is wrong with a set of questions (empty: valid): ids unique, 4-8 unique options
    with the answer exactly once at its letter, yes/no and number answers well formed, and
    no answer written into its question."""
    out, seen = [], set()
    for q in items:
        where = q.question_id
        if where in seen:
            out.append(f"{where}: duplicate question id")
        seen.add(where)
        if q.answer_type == "multiple_choice":
            n = len(q.options)
            if not MIN_OPTIONS <= n <= MAX_OPTIONS or len(set(q.options)) != n:
                out.append(f"{where}: {n} options (need {MIN_OPTIONS}-{MAX_OPTIONS}, unique)")
            elif q.options.count(q.answer_text) != 1 or \
                    q.options[LETTERS.index(q.answer)] != q.answer_text:
                out.append(f"{where}: answer {q.answer!r} is not the one option {q.answer_text!r}")
            if re.search(r"\b" + re.escape(q.answer_text.lower()) + r"\b", q.question.lower()):
                out.append(f"{where}: the question names its answer {q.answer_text!r}")
        elif q.answer_type == "yes_no" and q.answer not in ("yes", "no"):
            out.append(f"{where}: yes_no answer {q.answer!r}")
        elif q.answer_type == "number" and (not q.answer.isdigit() or re.search(
                r"\b" + q.answer + r"\b", re.sub(r"\d+\.\d s\b", "", q.question))):
            out.append(f"{where}: number answer {q.answer!r} malformed or in the question")
    return out


# ----------------------------------------------------------------------------- JSONL


def write_jsonl(rows: Iterable[dict[str, Any]], path: str | Path) -> Path:
    """One JSON object per line, keys sorted (byte-stable), written atomically."""
    target = Path(path)
    with atomic_path(target) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.writelines(json.dumps(r, sort_keys=True, ensure_ascii=False) + "\n" for r in rows)
    return target


def read_jsonl(path: str | Path) -> Iterator[dict[str, Any]]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: not found; materialize bench_items first")
    with open(p, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                yield json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{p}:{n}: not a JSON object: {err}") from None


def read_vqa(path: str | Path) -> list[VQAItem]:
    return [VQAItem.from_dict(d) for d in read_jsonl(path)]


def read_captions(path: str | Path) -> list[CaptionItem]:
    return [CaptionItem.from_dict(d) for d in read_jsonl(path)]
