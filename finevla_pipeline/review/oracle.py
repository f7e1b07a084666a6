"""The sim oracle reviewer (reviewer ``sim-oracle``), for ``format: maniskill`` sources only.

The simulator knows what happened in each episode: ``ground_truth.parquet`` in the sim
dataset directory (``finevla_policy.sim.recording``) holds, per episode, a ``steps`` column:
a JSON list of step records ``{name, arm, start, end (frames, end exclusive), facts}`` whose
``facts`` follow the ten dimensions of SPEC §5 (``action_sequence.primitive``,
``active_actor.arm``, ``target_object`` colour/category, ``contact_approach``,
``trajectory_orientation``, ``failure_recovery``, ``final_configuration``, ...), plus the
episode's ``objects``, ``scene`` and ``fps``.

The oracle judges a draft *step by step against those facts*, never by matching the draft's
words against the one-sentence ``fg_instruction``:

1. **Alignment.** Each draft step is aligned to the ground-truth (GT) steps it overlaps in
   time (the draft's ``_span_s`` slots, seconds -> frames at the episode's fps); drafts
   without spans are aligned by order (a monotone alignment maximising primitive matches).
   Each GT step is *owned* by the draft step that overlaps it most.
2. **Judgement** on the seven dimensions of SPEC §7, from the draft's structured slots where
   it has them, else from the literal words of its text, with explicit tolerances
   (:class:`Tolerances`):

   * temporal order: the draft's key events (grasp, release, lift, place, rotate) embed in
     the GT's key-event sequence in order, and the draft's spans run forward in time;
   * object identity: every object the draft names (slots or "the red cube" in the text)
     exists in the scene, and the manipulated one is the GT target;
   * actor identity: a named arm (left/right/both) is the GT step's arm;
   * contact region: the final-approach direction (``from above`` = moving down, ``from the
     left side`` = moving right) and any named contact part (top, middle, side, tip);
   * motion direction: translation directions on the dominant axes (a draft direction
     contradicted by the GT, or a dominant direction the GT does not have at all, fails;
     minor axes the draft leaves out are fine); vertical-axis rotation direction against
     the GT yaw change over the step (a yaw alignment under ``align_rotation_deg`` during
     an approach is not a rotation claim; rotations about other axes are not judged, since
     the GT records yaw only); a GT rotate step the draft never describes fails;
   * state transition: gripper state, a release that is really a missed grasp (or the
     reverse), the attempt number of a re-grasp, a named end location (zone / on top of),
     and GT grasp/release/retry events the draft leaves out;
   * hallucinated events: a draft step whose primitive matches none of the GT steps it
     overlaps, a failure/retry the GT does not have, or a step outside the episode.

3. **Decision.** All dimensions pass (or n/a): ``approve`` with the draft as written.
   Otherwise ``correct``, minimally: steps that are right keep their wording; each wrong step
   is replaced by text rendered from the GT facts of the GT steps it owns (rich, literal,
   egocentric wording, via the signal annotator's :func:`~finevla_pipeline.annotate.render.
   step_text`), or dropped when it owns none; missing key events are inserted in place. The
   note lists every correction.

It refuses any source that is not simulated, so it never touches real-data verdicts.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from finevla_pipeline.annotate.kinematic import KStep
from finevla_pipeline.annotate.render import step_text
from finevla_pipeline.annotate.schema import count_words
from finevla_pipeline.review.dimensions import DIMENSION_KEYS, VerdictError
from finevla_pipeline.review.security import ensure_bot
from finevla_pipeline.review.store import Item, ReviewStore
from finevla_pipeline.review.textdiff import normalize_steps

ORACLE = "sim-oracle"
GROUND_TRUTH_FILE = "ground_truth.parquet"
DEFAULT_FPS = 10.0

COLOURS = ("red", "blue", "green", "yellow", "white", "black", "orange", "purple", "wood",
           "wooden")
NOUNS = ("cube", "block", "bar", "zone", "drawer", "cup", "bottle", "box", "bowl")
_NOUN_ALIASES = {"block": {"block", "prism"}, "cube": {"cube", "block"}, "bar": {"bar"}}
CONTACT_WORDS = ("top", "middle", "side", "sides", "bottom", "tip", "handle", "edge", "centre",
                 "center")
_OPPOSITE = {"up": "down", "down": "up", "left": "right", "right": "left",
             "forward": "backward", "backward": "forward"}
# GT approach phrase -> the direction the gripper moves in its final approach
_APPROACH_MOVE = {"from above": "down", "from the left side": "right",
                  "from the right side": "left", "from the front": "backward",
                  "from behind": "forward", "from below": "up"}
KEY_CLASSES = ("grasp", "release", "lift", "place", "rotate")


@dataclass(frozen=True)
class Tolerances:
    """Where a draft may differ from the ground truth and still pass."""

    boundary_frames: int = 2  # a step's primitive may match GT steps this close to its span
    align_rotation_deg: float = 30.0  # yaw under this during an approach: not a rotation claim
    gt_rotation_deg: float = 10.0  # the GT's own threshold for naming a yaw rotation
    dominant_extent_m: float = 0.03  # a dominant draft direction absent from the GT fails above


TOL = Tolerances()


class OracleError(ValueError):
    pass


# --------------------------------------------------------------------------- ground truth


def _norm_rot(s: Any) -> str | None:
    t = str(s or "").lower().replace("-", "").replace(" ", "")
    if t in ("counterclockwise", "anticlockwise", "ccw"):
        return "counterclockwise"
    if t in ("clockwise", "cw"):
        return "clockwise"
    return None if t in ("", "none", "n/a") else "other"


def _gt_dirs(words: Any) -> tuple[str, ...]:
    if isinstance(words, list):
        return tuple(str(w) for w in words)
    out = []
    for w in re.findall(r"up|down|forward|backward|left|right", str(words or "").lower()):
        if w not in out:
            out.append(w)
    return tuple(out)


_GT_CLASS = {"approach": ("reach",), "descend": ("reach",), "grasp": ("grasp",),
             "retry": ("release", "reach"), "lift": ("lift",), "transport": ("carry",),
             "lower": ("place",), "release": ("release",), "retreat": ("reach",),
             "rotate": ("rotate",), "tilt": ("rotate",), "hold": ("hold",)}
_PRIM_CLASS = {"reach": "reach", "descend to grasp": "reach", "close gripper": "grasp",
               "open gripper and back off": "release", "carry": "carry", "lower": "place",
               "open gripper": "release", "retreat upward": "reach"}


@dataclass
class GTStep:
    index: int
    name: str
    arm: str
    start: int
    end: int
    facts: dict[str, Any]

    def f(self, dim: str, slot: str, default: Any = None) -> Any:
        return (self.facts.get(dim) or {}).get(slot, default)

    @property
    def classes(self) -> tuple[str, ...]:
        if self.name in _GT_CLASS:
            return _GT_CLASS[self.name]
        prim = str(self.f("action_sequence", "primitive", "") or "")
        return (_PRIM_CLASS.get(prim, prim.split(" ")[0] or "other"),)

    @property
    def gripper(self) -> str | None:
        return self.f("action_sequence", "gripper_state")

    @property
    def dirs(self) -> tuple[str, ...]:
        return _gt_dirs(self.f("trajectory_orientation", "translation_direction"))

    @property
    def extent(self) -> float:
        return float(self.f("trajectory_orientation", "extent_m", 0.0) or 0.0)

    @property
    def yaw(self) -> float:
        """Signed yaw change (deg, counterclockwise > 0); 0 when the GT gives no yaw."""
        if _norm_rot(self.f("trajectory_orientation", "rotation_direction")) == "other":
            return 0.0
        try:
            return float(self.f("trajectory_orientation", "rotation_angle_deg", 0.0) or 0.0)
        except (TypeError, ValueError):
            return 0.0

    @property
    def rotation(self) -> str | None:
        return _norm_rot(self.f("trajectory_orientation", "rotation_direction"))

    @property
    def failure(self) -> bool:
        ft = str(self.f("failure_recovery", "failure_type", "none") or "none")
        return self.name == "retry" or ft not in ("none", "")

    @property
    def attempt(self) -> int:
        return int(self.f("failure_recovery", "attempt_count", 1) or 1)

    @property
    def holding(self) -> bool:
        return "held" in str(self.f("final_configuration", "attachment", "")) or \
            self.gripper == "closed"

    @property
    def relation(self) -> str:
        return str(self.f("final_configuration", "relation", "") or "")


@dataclass
class Truth:
    """One episode's ground truth: structured steps plus the scene."""

    episode_index: int
    steps: list[GTStep]
    fps: float
    objects: list[str]
    zones: list[str]

    @property
    def target(self) -> dict[str, Any]:
        for s in self.steps:
            if s.facts.get("target_object"):
                return s.facts["target_object"]
        return {}

    def target_phrase(self) -> str:
        t = self.target
        col, cat = str(t.get("colour") or ""), str(t.get("category") or "object")
        if " with " in col:
            a, b = col.split(" with ", 1)
            return f"{a} {cat} with {b}"
        return f"{col} {cat}".strip()

    def things(self) -> list[tuple[set[str], str]]:
        """(colour words, noun) of everything in the scene: objects, the target, zones."""
        out: list[tuple[set[str], str]] = []
        t = self.target
        if t:
            cols = set(re.findall(r"[a-z]+", str(t.get("colour", "")).lower())) & set(COLOURS)
            for noun in {str(t.get("category", "")), *str(t.get("shape", "")).split()}:
                if noun in NOUNS:
                    out.append((cols, noun))
        for o in self.objects:
            parts = o.lower().split("_")
            out.append((set(parts[:-1]) & set(COLOURS), parts[-1]))
        for z in self.zones:
            out.append(({"green"} if z == "zone" else set(z.split("_")[:-1]) & set(COLOURS),
                        "zone"))
        return out


def _truth_from_row(r: dict[str, Any]) -> Truth | None:
    raw = r.get("steps")
    if not raw:
        return None
    recs = json.loads(raw) if isinstance(raw, str) else list(raw)
    steps = [GTStep(i, str(s.get("name", "")), str(s.get("arm", "main")), int(s["start"]),
                    int(s["end"]), dict(s.get("facts") or {}))
             for i, s in enumerate(recs) if isinstance(s, dict) and "start" in s]
    if not steps or not any(s.facts for s in steps):
        return None  # no structured facts: nothing the oracle can judge against
    scene = r.get("scene")
    scene = json.loads(scene) if isinstance(scene, str) and scene else (scene or {})
    objs = r.get("objects") or list((scene.get("objects") or {}).keys())
    return Truth(int(r["episode_index"]), steps, float(r.get("fps") or DEFAULT_FPS),
                 [str(o) for o in objs], [str(z) for z in (scene.get("zones") or {})])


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

    def truth(self, episode_index: int) -> Truth | None:
        r = self.by_episode.get(episode_index)
        return None if r is None else _truth_from_row(r)


# --------------------------------------------------------------------------- draft steps

_REACH = (r"\b(reach\w*|approach\w*|toward|retreat\w*|"
          r"mov\w* (?:the gripper|above|over|up|down|away))")
_TEXT_PRIMS = (("release", (r"\b(releas\w*|let(?:s)? go|open(?:s|ed|ing)? (?:its|the) "
                            r"(?:gripper|hand|fingers))")),
               ("grasp", (r"\b(grasp\w*|grab\w*|pick(?:s|ed)? up|pick\w*|clos\w* (?:its|the) "
                          r"(?:gripper|hand|fingers))")),
               ("lift", r"\b(lift\w*|rais\w*)"), ("rotate", r"\b(turn\w*|rotat\w*)"),
               ("place", r"\b(put\w*|plac\w*|stack\w*|set\w* (?:it )?down|lower\w*)"),
               ("push", r"\bpush\w*"), ("reach", _REACH))
_FAIL_TEXT = re.compile(r"did not hold|missed|fail\w*|slipp\w*|again")


def _text_classes(text: str) -> list[str]:
    t = text.lower()
    hits = []
    for name, pat in _TEXT_PRIMS:
        m = re.search(pat, t)
        if m:
            hits.append((m.start(), name))
    if any(n == "release" for _, n in hits) and re.search(r"did not hold|missed", t):
        hits = [h for h in hits if h[1] != "grasp"]  # "the grasp did not hold"
    return [n for _, n in sorted(hits)] or ["other"]


def _slot_class(prim: str, gripper: str | None) -> str:
    if prim in ("approach", "retreat"):
        return "reach"
    if prim == "move":
        return "carry" if gripper in ("closed", "closing") else "reach"
    return prim


@dataclass
class DStep:
    index: int
    text: str
    slots: dict[str, Any]
    span: tuple[int, int] | None  # frames [start, end)

    def s(self, dim: str, slot: str) -> Any:
        return (self.slots.get(dim) or {}).get(slot)

    @property
    def classes(self) -> list[str]:
        prim = self.s("action_sequence", "primitive")
        if prim:
            return [_slot_class(str(prim), self.s("action_sequence", "gripper_state"))]
        return _text_classes(self.text)

    @property
    def dirs(self) -> tuple[str, ...]:
        d = self.s("trajectory_orientation", "translation_direction")
        return tuple(d) if isinstance(d, list) else ()

    @property
    def extent(self) -> float:
        return float(self.s("trajectory_orientation", "extent_m") or 0.0)

    def rotation(self) -> tuple[str | None, str | None, float | None]:
        """(direction, axis, degrees) the step claims, from slots or the text."""
        d = self.s("trajectory_orientation", "rotation_direction")
        if d:
            ang = self.s("trajectory_orientation", "rotation_angle_deg")
            return (_norm_rot(d), self.s("trajectory_orientation", "rotation_axis") or
                    "vertical", None if ang is None else float(ang))
        t = self.text.lower()
        m = re.search(r"(counter[- ]?clockwise|anti[- ]?clockwise|clockwise)", t)
        if not m:
            return None, None, None
        axis = "vertical"
        if re.search(r"about the (left-right|lateral|forward|horizontal)", t):
            axis = "lateral" if re.search(r"left-right|lateral", t) else "forward"
        deg = re.search(r"(\d+(?:\.\d+)?)\s*degrees", t)
        return _norm_rot(m.group(1)), axis, float(deg.group(1)) if deg else None

    def arms(self) -> set[str]:
        a = self.s("active_actor", "actor")
        if a:
            return {"left"} if a.startswith("left") else {"right"} if a.startswith("right") \
                else {"left", "right"} if a.startswith("both") else set()
        t = self.text.lower()
        if re.search(r"\bboth (?:arms|hands|grippers)", t):
            return {"left", "right"}
        return set(re.findall(r"\b(left|right) (?:arm|hand|gripper)", t))

    def failure(self) -> bool | None:
        fr = self.slots.get("failure_recovery") or {}
        if fr.get("failure_type"):
            return True
        if "release" in self.classes and _FAIL_TEXT.search(self.text.lower()) and \
                re.search(r"did not hold|missed|fail", self.text.lower()):
            return True
        return None

    def attempt(self) -> int | None:
        fr = self.slots.get("failure_recovery") or {}
        if fr.get("attempt"):
            return int(fr["attempt"])
        m = re.search(r"attempt (\d+)", self.text.lower())
        return int(m.group(1)) if m else None

    def phrases(self) -> list[tuple[str | None, str]]:
        """(colour or None, noun) for every object phrase, in textual order (slots first)."""
        out: list[tuple[str | None, str]] = []
        tobj = self.slots.get("target_object") or {}
        if tobj.get("category") or tobj.get("colour"):
            cat = str(tobj.get("category") or "")
            col = str(tobj.get("colour") or "") or None
            words = cat.lower().split()
            noun = next((w for w in reversed(words) if w in NOUNS), None)
            colw = col or next((w for w in words if w in COLOURS), None)
            if noun:
                out.append((colw, noun))
        for m in re.finditer(r"\b(?:(" + "|".join(COLOURS) + r")\s+)?(" + "|".join(NOUNS) +
                             r")s?\b", self.text.lower()):
            ph = (m.group(1), m.group(2))
            if ph not in out:
                out.append(ph)
        return out


def draft_steps(steps: dict[str, str], slots: dict[str, Any] | None, fps: float
                ) -> list[DStep]:
    norm = normalize_steps(steps)
    raw_keys = sorted(steps, key=lambda k: int(k[4:]) if k[4:].isdigit() else 10**9)
    slots = slots or {}
    out = []
    for i, (key, text) in enumerate(norm.items()):
        sl = slots.get(raw_keys[i]) if i < len(raw_keys) else None
        sl = dict(sl) if isinstance(sl, dict) else {}
        span = sl.pop("_span_s", None)
        fr = None
        if isinstance(span, (list, tuple)) and len(span) == 2 and span[0] is not None:
            a = math.floor(float(span[0]) * fps + 1e-6)
            b = round(float(span[1] if span[1] is not None else span[0]) * fps) + 1
            fr = (a, max(b, a + 1))
        out.append(DStep(i, text, sl, fr))
    return out


# --------------------------------------------------------------------------- alignment

_COMPAT = {"reach": {"reach"}, "grasp": {"grasp"}, "release": {"release"},
           "lift": {"lift", "carry", "hold"}, "carry": {"carry", "lift", "place", "hold"},
           "place": {"place", "carry"}, "rotate": {"rotate"},
           "hold": {"hold", "lift", "carry"}, "push": {"push"}, "other": set()}


def compatible(d_class: str, gt: GTStep) -> bool:
    return bool(_COMPAT.get(d_class, set()) & set(gt.classes))


def _overlap(a: tuple[int, int], g: GTStep) -> int:
    return max(0, min(a[1], g.end) - max(a[0], g.start))


@dataclass
class Aligned:
    step: DStep
    group: list[GTStep]  # GT steps overlapping the step in time (or its order match)
    near: list[GTStep]  # group plus the GT steps within the boundary tolerance
    primary: GTStep | None
    owned: list[GTStep] = field(default_factory=list)


def align(ds: list[DStep], truth: Truth, tol: Tolerances = TOL) -> list[Aligned]:
    gts = truth.steps
    out: list[Aligned] = []
    if ds and all(d.span is not None for d in ds):
        for d in ds:
            assert d.span is not None
            group = [g for g in gts if _overlap(d.span, g) > 0]
            wide = (d.span[0] - tol.boundary_frames, d.span[1] + tol.boundary_frames)
            near = [g for g in gts if _overlap(wide, g) > 0]
            comp = [g for g in near if any(compatible(c, g) for c in d.classes)]
            pool = [g for g in group if g in comp] or comp or group
            primary = max(pool, key=lambda g: (_overlap(wide, g), -g.index)) if pool else None
            out.append(Aligned(d, group, near, primary))
        for g in gts:  # ownership: the step that aligned to g (most overlap), else most overlap
            over = [a for a in out if _overlap(a.step.span, g) > 0]  # type: ignore[arg-type]
            cands = [a for a in over if a.primary is g] or over
            if cands:
                max(cands, key=lambda a: _overlap(a.step.span, g)).owned.append(g)  # type: ignore[arg-type]
        return out
    # no spans: a monotone alignment of draft steps to GT steps maximising compatible matches
    # (several draft steps may share one GT step; a GT step may go unmatched)
    n, m = len(ds), len(gts)
    memo: dict[tuple[int, int], tuple[float, int | None]] = {}

    def best(i: int, j: int) -> float:
        if i == n:
            return 0.0
        if (i, j) not in memo:
            top, arg = best(i + 1, j), None
            for g in range(j, m):
                if any(compatible(c, gts[g]) for c in ds[i].classes):
                    v = 1.0 - 0.001 * (g - j) + best(i + 1, g)
                    if v > top:
                        top, arg = v, g
            memo[(i, j)] = (top, arg)
        return memo[(i, j)][0]

    best(0, 0)
    match: dict[int, int] = {}
    j = 0
    for i in range(n):
        g = memo[(i, j)][1]
        if g is not None:
            match[i] = j = g
    owners: dict[int, int] = {}
    for di, gi in sorted(match.items()):
        owners.setdefault(gi, di)
    for k, d in enumerate(ds):
        g = gts[match[k]] if k in match else None
        grp = [g] if g else []
        out.append(Aligned(d, grp, grp, g))
    for gi, di in owners.items():
        out[di].owned.append(gts[gi])
    return out


# --------------------------------------------------------------------------- judgement


@dataclass
class Finding:
    dimension: str
    step: int | None  # draft step index (0-based), None for an episode-level finding
    message: str
    insert_gt: GTStep | None = None  # a GT step the draft leaves out


@dataclass
class Judgement:
    verdicts: dict[str, str]
    findings: list[Finding]
    aligned: list[Aligned]
    truth: Truth

    @property
    def failed(self) -> list[str]:
        return [k for k, v in self.verdicts.items() if v == "fail"]


def _lcs(a: list[str], b: list[str]) -> int:
    t = [[0] * (len(b) + 1) for _ in range(len(a) + 1)]
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            same = a[i - 1] == b[j - 1] or (a[i - 1] == "place" and b[j - 1] == "release")
            t[i][j] = t[i - 1][j - 1] + 1 if same else max(t[i - 1][j], t[i][j - 1])
    return t[-1][-1]


def _dedupe(xs: list[str]) -> list[str]:
    return [x for k, x in enumerate(xs) if k == 0 or xs[k - 1] != x]


def _thing_ok(ph: tuple[str | None, str], things: list[tuple[set[str], str]]) -> bool:
    col, noun = ph
    for cols, n in things:
        nouns = _NOUN_ALIASES.get(n, {n})
        if noun in nouns and (col is None or col in cols or
                              (col in ("wood", "wooden") and n == "bar")):
            return True
    return False


def _is_target(ph: tuple[str | None, str], truth: Truth) -> bool:
    t = truth.target
    cols = set(re.findall(r"[a-z]+", str(t.get("colour", "")).lower()))
    nouns = _NOUN_ALIASES.get(str(t.get("category", "")), {str(t.get("category", ""))})
    return ph[1] in nouns and (ph[0] is None or ph[0] in cols or
                               (ph[0] == "wooden" and "wood" in cols))


def passed_here(findings: list[Finding], step: int) -> set[str]:
    """The dimensions with no finding yet for ``step`` (any dimension not yet failed)."""
    return set(DIMENSION_KEYS) - {f.dimension for f in findings if f.step == step}


def _dim(findings: list[Finding], dim: str, step: int | None, msg: str, **kw: Any) -> None:
    findings.append(Finding(dim, step, msg, **kw))


def judge(steps: dict[str, str], slots: dict[str, Any] | None, truth: Truth,
          tol: Tolerances = TOL) -> Judgement:
    """Per-dimension verdicts of one draft against the episode's structured ground truth."""
    ds = draft_steps(steps, slots, truth.fps)
    al = align(ds, truth, tol)
    fnd: list[Finding] = []
    passed: set[str] = set()
    things = truth.things()
    last_end = truth.steps[-1].end

    prev_start = -1
    for a in al:
        d, k = a.step, a.step.index
        name = f"Step{k + 1}"
        grp, near, p = a.group, a.near, a.primary
        classes = d.classes
        # --- temporal order: spans run forward
        if d.span is not None:
            if d.span[0] < prev_start:
                _dim(fnd, "temporal_order", k, f"{name} starts before the previous step")
            prev_start = d.span[0]
        # --- hallucinated events: a step outside the episode, or a primitive that matches
        # none of the GT steps at its time
        if d.span is not None and d.span[0] >= last_end:
            _dim(fnd, "hallucinated_events", k, f"{name} is after the episode's last step")
            continue
        if p is None or not all(any(compatible(c, g) for g in near) for c in classes
                                if c != "other"):
            gt_names = "/".join(g.name for g in grp) or "nothing"
            _dim(fnd, "hallucinated_events", k,
                 f"{name} describes {'+'.join(classes)}; the ground truth at that time is "
                 f"{gt_names}")
        else:
            passed.add("hallucinated_events")
        ctx = near or ([p] if p else [])
        # --- actor identity
        arms = d.arms()
        if arms and ctx:
            gt_arms = {g.arm for g in ctx}
            if arms <= gt_arms:
                passed.add("actor_identity")
            else:
                who = "the arm (single-arm robot)" if gt_arms == {"main"} else \
                    " and ".join(sorted(gt_arms)) + " arm"
                _dim(fnd, "actor_identity", k,
                     f"{name} names the {' and '.join(sorted(arms))} arm; it is {who}")
        # --- object identity
        phs = d.phrases()
        for j, ph in enumerate(phs):
            label = " ".join(x for x in ph if x)
            if not _thing_ok(ph, things):
                _dim(fnd, "object_identity", k, f"{name} names a {label}, which is not in "
                     f"the scene (target: {truth.target_phrase()})")
            elif j == 0 and ph[1] != "zone" and not _is_target(ph, truth) and \
                    set(classes) & {"grasp", "lift", "carry", "place", "rotate", "hold"}:
                _dim(fnd, "object_identity", k, f"{name} manipulates the {label}; the target "
                     f"is the {truth.target_phrase()}")
            else:
                passed.add("object_identity")
        # --- contact region: approach direction and named contact parts
        ad = d.s("contact_approach", "approach_direction")
        if ad and ctx:
            gts_app = {_APPROACH_MOVE.get(str(g.f("contact_approach", "approach_direction")))
                       for g in ctx} - {None}
            if gts_app:
                if ad in gts_app:
                    passed.add("contact_region")
                else:
                    _dim(fnd, "contact_region", k, f"{name} comes in moving {ad}; the ground "
                         f"truth approach is {'/'.join(sorted(gts_app))}")
        regions = [str(g.f("contact_approach", "contact_region", "")) for g in truth.steps]
        regions = [r for r in regions if r and r != "none"]
        cr = d.s("contact_approach", "contact_region")
        words = set(re.findall(r"[a-z]+", str(cr).lower())) if cr else (
            set(re.findall(r"[a-z]+", d.text.lower())) & set(CONTACT_WORDS)
            if "grasp" in classes and not re.search(r"on top of|top of the", d.text.lower())
            else set())
        words &= set(CONTACT_WORDS)
        if words and regions:
            gtw = set(re.findall(r"[a-z]+", " ".join(regions).lower()))
            gtw |= {"side"} if "sides" in gtw else set()
            gtw |= {"centre", "center"} if "middle" in gtw else set()
            if words <= gtw | {"sides"}:
                passed.add("contact_region")
            else:
                _dim(fnd, "contact_region", k, f"{name} grasps the {'/'.join(sorted(words))};"
                     f" the ground truth contact is {regions[0]}")
        # --- motion direction: translation on the dominant axes
        if d.dirs and ctx:
            allowed = set().union(*(g.dirs for g in ctx))
            pdirs = set(p.dirs) if p else set()
            bad = []
            for j, w in enumerate(d.dirs):
                if w in allowed:
                    continue
                if _OPPOSITE[w] in pdirs:
                    bad.append(f"{w} (ground truth: {_OPPOSITE[w]})")
                elif j == 0 and d.extent >= tol.dominant_extent_m:
                    bad.append(f"{w} (ground truth: {' and '.join(p.dirs) if p and p.dirs else 'no motion along that axis'})")
            if bad:
                _dim(fnd, "motion_direction", k, f"{name} moves {', '.join(bad)}")
            else:
                passed.add("motion_direction")
        # --- motion direction: rotation
        rdir, raxis, rdeg = d.rotation()
        gt_rot_step = any(g.name in ("rotate", "tilt") for g in grp)
        if rdir and ctx:
            own = a.owned or grp
            yaw = sum(g.yaw for g in own) if own else 0.0
            gdir = None if abs(yaw) < tol.gt_rotation_deg else (
                "counterclockwise" if yaw > 0 else "clockwise")
            if raxis != "vertical" or rdir == "other":
                if gt_rot_step and raxis != "vertical":
                    _dim(fnd, "motion_direction", k, f"{name} rotates about the {raxis} axis; "
                         "the ground truth rotates about the vertical")
                # the GT records yaw only: a rotation about another axis is not judged
            elif gdir == rdir:
                passed.add("motion_direction")
            elif gdir is None:
                small = (rdeg or 0.0) < tol.align_rotation_deg and "reach" in classes
                if not small and "rotate" in classes:
                    if not gt_rot_step and "hallucinated_events" in passed_here(fnd, k):
                        _dim(fnd, "hallucinated_events", k, f"{name}: a rotation that does "
                             "not happen")
                elif not small:
                    _dim(fnd, "motion_direction", k, f"{name} rotates {rdir} by about "
                         f"{round(rdeg or 0)} degrees; the ground truth has no rotation there")
            else:
                if (rdeg or 0.0) < tol.align_rotation_deg and abs(yaw) < tol.align_rotation_deg \
                        and "reach" in classes:
                    pass  # both small alignments of the approach: not a rotation claim
                else:
                    _dim(fnd, "motion_direction", k, f"{name} rotates {rdir}; the ground truth"
                         f" rotates {gdir} by about {round(abs(yaw))} degrees")
        elif gt_rot_step and "rotate" in classes:
            pass  # a rotation step without a stated direction: nothing to contradict
        # --- state transition: gripper state, failure vs success, attempt, end location
        gs = d.s("action_sequence", "gripper_state")
        if gs and ctx:
            closed = gs in ("closed", "closing")
            gt_states = {g.gripper for g in ctx} - {None}
            ok = any((s in ("closed", "closing")) == closed for s in gt_states) if gt_states \
                else True
            if ok:
                passed.add("state_transition")
            else:
                _dim(fnd, "state_transition", k, f"{name}: gripper {gs}; the ground truth "
                     f"gripper is {'/'.join(sorted(gt_states))}")
        if "release" in classes and p is not None:
            claims_fail = bool(d.failure())
            gt_fail = any(g.failure and "release" in g.classes for g in near)
            gt_plain = any(g.name == "release" for g in near)
            if gt_fail and not claims_fail and not gt_plain:
                _dim(fnd, "state_transition", k, f"{name} lets go of the object; the ground "
                     "truth is a missed grasp (the gripper reopens and backs off to retry)")
            elif claims_fail and not gt_fail:
                _dim(fnd, "hallucinated_events", k, f"{name} reports a failed grasp; the "
                     "grasp held")
            elif gt_fail or gt_plain:
                passed.add("state_transition")
        att = d.attempt()
        if att is not None and "grasp" in classes and ctx:
            gatt = max((g.attempt for g in ctx if "grasp" in g.classes), default=None)
            if gatt is not None and gatt != att:
                _dim(fnd, "state_transition", k, f"{name} says attempt {att}; it is attempt "
                     f"{gatt}")
        for m in re.finditer(r"\b(?:in|into|inside) the (left |right |green |blue |red )?zone"
                             r"|\bon (?:top of )?the (red|blue|yellow|green) (?:cube|block)",
                             d.text.lower()):
            claim = m.group(0)
            final = truth.steps[-1].relation.lower()
            rels = {g.relation.lower() for g in truth.steps}
            side = (m.group(1) or m.group(2) or "").strip()
            target_rel = [r for r in rels if ("zone" in r) == ("zone" in claim)
                          and ("zone" in r or "on top" in r)]
            if not target_rel:
                continue
            if any(side in r for r in target_rel) or not side:
                passed.add("state_transition")
            else:
                _dim(fnd, "state_transition", k, f"{name} ends '{claim}'; the ground truth "
                     f"is {final}")

    # --- temporal order: key events embed in the GT's key-event order
    dk = _dedupe([c for a in al for c in a.step.classes if c in KEY_CLASSES])
    gk = _dedupe([c for g in truth.steps for c in g.classes if c in KEY_CLASSES])
    matchable = [c for c in dk if c in gk or c == "place" and "release" in gk]
    if _lcs(matchable, gk) < len(matchable):
        _dim(fnd, "temporal_order", None, f"the draft's events ({' > '.join(dk)}) are out of "
             f"the ground truth's order ({' > '.join(gk)})")
    elif len(ds) > 1:
        passed.add("temporal_order")

    # --- omissions: GT key events no draft step describes
    covered: set[int] = set()
    for a in al:
        for g in a.near:
            if any(compatible(c, g) for c in a.step.classes):
                covered.add(g.index)
        if any(c in ("place", "release") for c in a.step.classes):
            covered |= {g.index for g in a.near if g.name == "retry"}
        if "place" in a.step.classes and not any("release" in b.step.classes for b in al):
            # "place it in the zone" folds the release in when no step names it
            covered |= {g.index for g in truth.steps if g.name == "release"}
    if all(d.span is None for d in ds):
        # without spans only the order match says what is covered; text drafts often fold
        # release into "place it in the zone"
        covered = {a.primary.index for a in al if a.primary is not None}
        if any("place" in a.step.classes for a in al):
            covered |= {g.index for g in truth.steps if g.name == "release"}
    for g in truth.steps:
        if g.index in covered:
            continue
        if g.name in ("rotate", "tilt"):
            _dim(fnd, "motion_direction", None, f"the {g.name} ({round(abs(g.yaw))} degrees) "
                 "is missing", insert_gt=g)
        elif g.name in ("grasp", "release", "retry"):
            what = "missed grasp and retry" if g.name == "retry" else g.name
            _dim(fnd, "state_transition", None, f"the {what} at frame {g.start} is missing",
                 insert_gt=g)

    failed = {f.dimension for f in fnd}
    verdicts = {k: "fail" if k in failed else "pass" if k in passed else "na"
                for k in DIMENSION_KEYS}
    if verdicts["hallucinated_events"] == "na":
        verdicts["hallucinated_events"] = "pass"
    if verdicts["temporal_order"] == "na" and len(ds) > 1:
        verdicts["temporal_order"] = "pass"
    return Judgement(verdicts, fnd, al, truth)


# --------------------------------------------------------------------------- rendering

_KPRIM = {"approach": "approach", "descend": "approach", "grasp": "grasp", "retry": "release",
          "lift": "lift", "transport": "move", "lower": "place", "release": "release",
          "retreat": "retreat", "rotate": "rotate", "tilt": "rotate", "hold": "hold"}


def render_gt_step(g: GTStep, truth: Truth) -> str:
    """One literal, egocentric sentence from a GT step's facts (the signal annotator's
    wording, with the GT's target name, contact region and end location added)."""
    fps = truth.fps
    dirs = g.dirs if g.extent >= 0.015 else ()
    rot = g.rotation if g.rotation in ("clockwise", "counterclockwise") else None
    kprim = _KPRIM.get(g.name, "other" if g.name not in ("hold",) else "hold")
    ks = KStep(start=g.start, stop=g.end, start_s=g.start / fps, end_s=g.end / fps,
               primitive=kprim, actors=(g.arm,), gripper_state=g.gripper,
               translation=dirs if g.name != "retry" else (), extent_m=g.extent or None,
               rotation_axis="vertical" if rot and g.name != "tilt" else None,
               rotation_direction=rot if g.name != "tilt" else None,
               rotation_deg=abs(g.yaw) if rot else None,
               approach=_APPROACH_MOVE.get(str(g.f("contact_approach", "approach_direction")))
               if g.name == "descend" else None,
               retry=g.name == "grasp" and g.attempt > 1,
               attempt=g.attempt if g.attempt > 1 else None,
               failure="missed_grasp" if g.name == "retry" else None,
               target=truth.target_phrase() or None)
    txt = step_text(ks).rstrip(".")
    extra = ""
    if g.name == "grasp":
        cr = str(g.f("contact_approach", "contact_region", "") or "")
        if cr and cr != "none":
            extra += f", gripping its {cr.replace(',', '')}"
    elif g.name == "retry" and dirs:
        extra += (f", and backs off {' and '.join(dirs)} about {round(g.extent * 100)} cm "
                  "to try again")
    elif g.name == "tilt":
        extra += f", {g.f('trajectory_orientation', 'rotation_direction')}"
    if g.name in ("lower", "release", "hold") and g.relation and g.relation not in (
            "on the table", "lifted in the air"):
        extra += f", {g.relation}" if g.name != "hold" else ""
    elif g.name in ("lift", "hold") and g.relation == "lifted in the air":
        extra += ", holding it in the air"
    return txt + extra + "."


# --------------------------------------------------------------------------- correction


@dataclass
class Correction:
    steps: list[str]
    notes: list[str]


def correct(j: Judgement) -> Correction:
    """Keep the right steps' wording; replace the wrong ones from the GT facts they own."""
    truth = j.truth
    bad: dict[int, list[Finding]] = {}
    for f in j.findings:
        if f.step is not None:
            bad.setdefault(f.step, []).append(f)
    inserts = sorted({f.insert_gt.index: f.insert_gt for f in j.findings
                      if f.insert_gt is not None}.values(), key=lambda g: g.start)
    # an episode-level order failure: replace the steps that are out of order
    if any(f.dimension == "temporal_order" and f.step is None for f in j.findings):
        gk_pos = {g.index: n for n, g in enumerate(truth.steps)}
        last = -1
        for a in j.aligned:
            pos = gk_pos[a.primary.index] if a.primary is not None else None
            if pos is not None and pos < last:
                bad.setdefault(a.step.index, []).append(
                    Finding("temporal_order", a.step.index, "out of order"))
            elif pos is not None:
                last = pos
    used: set[int] = set()
    out: list[str] = []
    notes: list[str] = []

    def emit_inserts(before: int | None) -> None:
        while inserts and (before is None or inserts[0].index < before):
            g = inserts.pop(0)
            if g.index not in used:
                used.add(g.index)
                out.append(render_gt_step(g, truth))
                notes.append(f"inserted the missing {g.name} (ground-truth step {g.index + 1})")

    for a in j.aligned:
        d = a.step
        if a.primary is not None:
            emit_inserts(a.primary.index)  # missing GT steps that come before this one
        if d.index not in bad:
            out.append(d.text)
            used |= {g.index for g in a.owned if any(compatible(c, g) for c in d.classes)}
            continue
        why = "; ".join(f"{f.dimension}: {f.message}" for f in bad[d.index])
        own = [g for g in (a.owned or ([a.primary] if a.primary else [])) if g.index not in used]
        if not own:
            notes.append(f"dropped Step{d.index + 1} ({why})")
            continue
        used |= {g.index for g in own}
        out.append(" ".join(render_gt_step(g, truth) for g in own))
        notes.append(f"rewrote Step{d.index + 1} from ground-truth step(s) "
                     f"{', '.join(str(g.index + 1) for g in own)} ({why})")
    emit_inserts(None)
    return Correction(out, notes)


# --------------------------------------------------------------------------- reviewing


@dataclass
class OracleReport:
    approved: int = 0
    corrected: int = 0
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
    rep = OracleReport()
    for it in store.queue(source=source, status="pending", limit=10**6):
        _review_one(store, it, gt, rep)
    return rep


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
                               + ". " + "; ".join(corr.notes))
        else:
            res = store.decide(it.id, ORACLE, "approve", base_version=lease.item.version,
                               steps=None, verdicts=j.verdicts,
                               note="matches the sim ground truth on every dimension")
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
