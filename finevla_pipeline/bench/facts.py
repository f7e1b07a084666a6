"""Atomic facts of one benchmark episode: the unit both tracks are built from.

An :class:`AtomicFact` states one value of one slot of one dimension (SPEC §5), for one
step or for the whole episode, with the evidence it comes from. Two producers:

- :func:`facts_from_sim_steps`: the sim ground truth's per-step ``facts`` (the ``steps``
  column of ``ground_truth.parquet``, written by ``finevla_policy.sim.recording``);
- :func:`facts_from_slots`: verified slot values of a real episode (the draft's
  ``slots_json`` of a record a reviewer approved as drafted).

Facts are emitted when a value *changes* from the previous step (or first appears), so a
value held over eight steps is one fact, not eight.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from finevla_pipeline.bench.vocab import direction_tokens
from finevla_policy.vocab import DIRECTION_ORDER as DIR_ORDER

DIMENSIONS = (
    "active_actor", "target_object", "initial_configuration",
    "action_sequence", "contact_approach", "trajectory_orientation", "body_motion",
    "object_interaction", "final_configuration", "failure_recovery",
)
AXES: dict[str, tuple[str, ...]] = {
    "grounding": ("active_actor", "target_object", "initial_configuration"),
    "action": ("action_sequence", "contact_approach", "trajectory_orientation", "body_motion"),
    "state": ("object_interaction", "final_configuration", "failure_recovery"),
}
# the sim's primitive wording (finevla_policy.sim.facts.PRIMITIVES keys) -> our vocabulary
SIM_PRIMITIVE = {"approach": "reach", "descend": "descend", "grasp": "grasp", "retry": "retry",
                 "lift": "lift", "transport": "carry", "lower": "lower", "release": "release",
                 "retreat": "retreat", "rotate": "rotate", "hold": "hold", "tilt": "tilt"}
GRIP_STEPS = {"grasp", "release", "retry"}


@dataclass(frozen=True)
class AtomicFact:
    """One ground-truth value. ``vocab`` names its closed vocabulary, "number" or "" (free
    text); ``step`` is the 1-based GT step (None: the whole episode)."""

    fact_id: str
    episode_id: str
    dimension: str
    slot: str
    value: str
    vocab: str
    text: str
    step: int | None
    span_s: tuple[float, float]
    evidence: str

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["span_s"] = list(self.span_s)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AtomicFact:
        return cls(**{**d, "span_s": tuple(d["span_s"])})


@dataclass(frozen=True)
class EpisodeFacts:
    episode_id: str
    source: str
    task: str
    duration_s: float
    step_names: tuple[str, ...]  # our primitive vocabulary, one per GT step
    objects: tuple[str, ...]  # scene object names ("red cube", ...)
    facts: tuple[AtomicFact, ...]
    target: str = ""  # the manipulated object's name, where known ("red cube")


class _Facts:
    """Accumulates facts of one episode with ids in emission order."""

    def __init__(self, episode_id: str):
        self.eid = episode_id
        self.items: list[AtomicFact] = []

    def add(self, dim: str, slot: str, value: Any, vocab: str, text: str, step: int | None,
            span: tuple[float, float], evidence: str) -> None:
        fid = f"{self.eid}#f{len(self.items) + 1:02d}"
        self.items.append(AtomicFact(fid, self.eid, dim, slot, str(value), vocab, text, step,
                                     (round(span[0], 2), round(span[1], 2)), evidence))


def _nice(name: str) -> str:
    return name.replace("_", " ")


def _colour_of(obj: dict[str, Any]) -> str:
    return str(obj.get("colour", ""))


def facts_from_sim_steps(episode_id: str, steps: list[dict[str, Any]], fps: float,
                         arms: list[str], objects: list[str], target: str) -> list[AtomicFact]:
    """Facts of one sim episode from its GT ``steps`` records (see module docstring)."""
    if not steps:
        raise ValueError(f"{episode_id}: ground truth has no steps")
    f = _Facts(episode_id)
    dur = (max(int(s["end"]) for s in steps)) / fps
    whole = (0.0, dur)
    _episode_level(f, steps[0]["facts"], steps, arms, objects, target, whole)
    prev: dict[tuple[str, str], str] = {}
    for k, s in enumerate(steps, start=1):
        span = (int(s["start"]) / fps, int(s["end"]) / fps)
        _step_level(f, k, s, span, prev, bimanual=len(arms) > 1)
    _final_level(f, steps, target, whole)
    return f.items


def _episode_level(f: _Facts, first: dict[str, Any], steps: list[dict[str, Any]],
                   arms: list[str], objects: list[str], target: str,
                   whole: tuple[float, float]) -> None:
    tgt = first["target_object"]
    name = _nice(target)
    ev = "ground_truth.steps[0].facts"
    f.add("target_object", "colour", _colour_of(tgt), "colour",
          f"The target object is {_colour_of(tgt)}.", None, whole, ev + ".target_object.colour")
    f.add("target_object", "category", tgt["category"], "category",
          f"The target object is a {tgt['category']}.", None, whole, ev + ".target_object.category")
    if len(objects) > 1:
        f.add("target_object", "spatial_reference", tgt["spatial_reference"], "",
              f"The {name} is {tgt['spatial_reference']}.", None, whole,
              ev + ".target_object.spatial_reference")
    if len(arms) == 1:
        f.add("active_actor", "end_effector", first["active_actor"]["end_effector"],
              "end_effector", f"A single arm with a {first['active_actor']['end_effector']} acts.",
              None, whole, ev + ".active_actor.end_effector")
    init = first["initial_configuration"]
    f.add("initial_configuration", "relation", init["relation"], "relation",
          f"At the start the {name} is {init['relation']}.", None, whole,
          ev + ".initial_configuration.relation")
    if init["pose"].split(" ")[0] in ("standing", "lying", "tilted"):
        f.add("initial_configuration", "pose", _pose_value(init["pose"]), "pose",
              f"At the start the {name} is {init['pose']}.", None, whole,
              ev + ".initial_configuration.pose")
    body = first["body_motion"]
    f.add("body_motion", "base", body["base"], "motion", f"The robot base is {body['base']}.",
          None, whole, ev + ".body_motion.base")
    f.add("body_motion", "camera", body["camera"], "motion", f"The camera is {body['camera']}.",
          None, whole, ev + ".body_motion.camera")


def _pose_value(words: str) -> str:
    if words.startswith("standing upright"):
        return words
    return "lying flat" if words.startswith("lying") else "tilted"


def _step_level(f: _Facts, k: int, s: dict[str, Any], span: tuple[float, float],
                prev: dict[tuple[str, str], str], bimanual: bool) -> None:
    facts, name = s["facts"], s["name"]
    prim = SIM_PRIMITIVE.get(name, name)
    ev = f"ground_truth.steps[{k - 1}].facts"
    f.add("action_sequence", "primitive", prim, "primitive", f"Step {k}: the robot does '{prim}'.",
          k, span, f"ground_truth.steps[{k - 1}].name")
    grip = facts["action_sequence"]["gripper_state"]
    if prev.get(("g", "")) != grip:
        f.add("action_sequence", "gripper_state", grip, "gripper",
              f"Step {k}: the gripper is {grip}.", k, span, ev + ".action_sequence.gripper_state")
        prev[("g", "")] = grip
    if bimanual:
        arm = facts["active_actor"]["arm"]
        f.add("active_actor", "arm", arm, "arm", f"Step {k}: the {arm} acts.", k, span,
              ev + ".active_actor.arm")
    _motion_facts(f, k, facts, span, ev)
    ca = facts["contact_approach"]
    if ca["approach_direction"] != "n/a" and prev.get(("a", "")) != ca["approach_direction"]:
        f.add("contact_approach", "approach_direction", ca["approach_direction"], "approach",
              f"Step {k}: the gripper approaches {ca['approach_direction']}.", k, span,
              ev + ".contact_approach.approach_direction")
        prev[("a", "")] = ca["approach_direction"]
    if name == "grasp" and ca["contact_region"] != "none":
        f.add("contact_approach", "contact_region", ca["contact_region"], "",
              f"Step {k}: the gripper contacts the object's {ca['contact_region']}.", k, span,
              ev + ".contact_approach.contact_region")
    fr = facts["failure_recovery"]
    if fr["failure_type"] != "none":
        f.add("failure_recovery", "failure_type", _nice(fr["failure_type"]), "failure",
              f"Step {k}: the grasp fails ({_nice(fr['failure_type'])}).", k, span,
              ev + ".failure_recovery.failure_type")


def _motion_facts(f: _Facts, k: int, facts: dict[str, Any], span: tuple[float, float],
                  ev: str) -> None:
    tr = facts["trajectory_orientation"]
    dirs = direction_tokens(tr["translation_direction"])
    if dirs and float(tr.get("extent_m", 0.0)) >= 0.02:
        f.add("trajectory_orientation", "translation_direction", " and ".join(dirs), "direction",
              f"Step {k}: the gripper moves {' and '.join(dirs)}.", k, span,
              ev + ".trajectory_orientation.translation_direction")
    rot = tr["rotation_direction"]
    if rot in ("clockwise", "counter-clockwise"):
        f.add("trajectory_orientation", "rotation_direction", rot, "rotation",
              f"Step {k}: the gripper rotates {rot}.", k, span,
              ev + ".trajectory_orientation.rotation_direction")
        deg = int(round(abs(float(tr["rotation_angle_deg"])) / 45.0) * 45)
        if deg:
            f.add("trajectory_orientation", "rotation_angle_deg", deg, "number",
                  f"Step {k}: the rotation is about {deg} degrees.", k, span,
                  ev + ".trajectory_orientation.rotation_angle_deg")


def _final_level(f: _Facts, steps: list[dict[str, Any]], target: str,
                 whole: tuple[float, float]) -> None:
    last = steps[-1]["facts"]
    name = _nice(target)
    ev = f"ground_truth.steps[{len(steps) - 1}].facts"
    fin = last["final_configuration"]
    f.add("final_configuration", "relation", fin["relation"], "relation",
          f"At the end the {name} is {fin['relation']}.", None, whole,
          ev + ".final_configuration.relation")
    if fin["pose"].split(" ")[0] in ("standing", "lying", "tilted"):
        f.add("final_configuration", "pose", _pose_value(fin["pose"]), "pose",
              f"At the end the {name} is {fin['pose']}.", None, whole,
              ev + ".final_configuration.pose")
    f.add("final_configuration", "attachment", fin["attachment"], "attachment",
          f"At the end the {name} is {fin['attachment']}.", None, whole,
          ev + ".final_configuration.attachment")
    others = _other_effects(steps)
    for obj, effect in sorted(others.items()):
        f.add("object_interaction", "effect", effect, "effect",
              f"The {_nice(obj)} is {effect} during the episode.", None, whole,
              "ground_truth.steps[*].facts.object_interaction.non_target_objects")
    attempts = max(int(s["facts"]["failure_recovery"]["attempt_count"]) for s in steps)
    f.add("failure_recovery", "attempt_count", attempts, "number",
          f"The robot makes {attempts} grasp attempt{'s' if attempts != 1 else ''}.", None, whole,
          "ground_truth.steps[*].facts.failure_recovery.attempt_count")
    if attempts == 1:
        f.add("failure_recovery", "failure_type", "no failure", "failure",
              "The grasp succeeds on the first attempt (no failure).", None, whole,
              "ground_truth.steps[*].facts.failure_recovery.failure_type")


def _other_effects(steps: list[dict[str, Any]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for s in steps:
        for obj, eff in s["facts"]["object_interaction"]["non_target_objects"].items():
            if obj == "none":
                continue
            moved = str(eff).startswith("displaced")
            if moved or obj not in out:
                out[obj] = "displaced" if moved else "untouched"
    return out


def facts_from_truth(truth: Any, episode_id: str, source: str, task: str) -> EpisodeFacts:
    """An :class:`EpisodeFacts` from the typed GT record of one sim episode
    (``finevla_policy.sim.recording.EpisodeTruth``); ``task`` is the raw instruction."""
    steps = [{"name": s.name, "arm": s.arm, "start": s.start, "end": s.end, "facts": s.facts}
             for s in truth.steps]
    objects = list(truth.objects)
    target = truth.target or (objects[0] if objects else "object")
    try:
        facts = facts_from_sim_steps(episode_id, steps, truth.fps, list(truth.arms or ("main",)),
                                     objects, target)
    except KeyError as err:
        raise ValueError(f"{episode_id}: ground-truth step facts lack {err}") from None
    names = tuple(SIM_PRIMITIVE.get(s["name"], s["name"]) for s in steps)
    return EpisodeFacts(episode_id, source, task,
                        round(max(int(s["end"]) for s in steps) / truth.fps, 2), names,
                        tuple(_nice(o) for o in objects), tuple(facts), _nice(target))


# slots of the annotation schema (assets/schema/fine_grained.yaml) -> (vocab, question-able)
SLOT_VOCAB = {("action_sequence", "primitive"): "primitive",
              ("action_sequence", "gripper_state"): "gripper",
              ("active_actor", "actor"): "arm",
              ("contact_approach", "approach_direction"): "approach",
              ("trajectory_orientation", "translation_direction"): "direction",
              ("trajectory_orientation", "rotation_direction"): "rotation",
              ("target_object", "colour"): "colour",
              ("target_object", "category"): "category",
              ("body_motion", "base"): "motion", ("body_motion", "camera"): "motion"}
SCHEMA_PRIMITIVE = {"approach": "reach", "move": "carry", "place": "lower"}
ACTOR = {"left_arm": "left arm", "right_arm": "right arm", "both_arms": "both arms",
         "left_hand": "left arm", "right_hand": "right arm", "both_hands": "both arms"}
ROT = {"counterclockwise": "counter-clockwise", "clockwise": "clockwise"}
# the schema's approach_direction is the direction of travel into contact
APPROACH_FROM = {"down": "from above", "right": "from the left side",
                 "left": "from the right side", "forward": "from the front",
                 "backward": "from behind"}


def slot_value(dim: str, slot: str, value: Any) -> str | None:
    """A schema slot value in the bench vocabulary (None: not expressible)."""
    if isinstance(value, list):
        value = " and ".join(d for d in DIR_ORDER if d in value)
    if value is None or isinstance(value, (dict, bool)):
        return None
    v = str(value)
    if (dim, slot) == ("action_sequence", "primitive"):
        return SCHEMA_PRIMITIVE.get(v, v)
    if (dim, slot) == ("active_actor", "actor"):
        return ACTOR.get(v)
    if (dim, slot) == ("trajectory_orientation", "rotation_direction"):
        return ROT.get(v)
    if (dim, slot) == ("contact_approach", "approach_direction"):
        return APPROACH_FROM.get(v)
    return v


def facts_from_slots(episode_id: str, source: str, task: str,
                     slots: dict[str, dict[str, Any]]) -> EpisodeFacts:
    """Facts of a real episode from verified step slots (``{"Step1": {dim: {slot: v}}}``)."""
    f = _Facts(episode_id)
    names, end = [], 0.0
    prev: dict[tuple[str, str], str] = {}
    for k, key in enumerate(sorted(slots, key=lambda s: int(s.removeprefix("Step"))), start=1):
        entry = slots[key]
        span = tuple(entry.get("_span_s") or (0.0, 0.0))
        end = max(end, float(span[1]))
        for dim in DIMENSIONS:
            for slot, raw in sorted((entry.get(dim) or {}).items()):
                value = slot_value(dim, slot, raw)
                vocab = SLOT_VOCAB.get((dim, slot), "")
                if value is None or (slot != "primitive" and prev.get((dim, slot)) == value):
                    continue
                prev[(dim, slot)] = value
                if slot == "primitive":
                    names.append(value)
                f.add(dim, slot, value, vocab, f"Step {k}: {dim} {slot} is {value}.", k,
                      (float(span[0]), float(span[1])), f"verified slots {key}.{dim}.{slot}")
    if not f.items:
        raise ValueError(f"{episode_id}: the verified slots hold no facts")
    return EpisodeFacts(episode_id, source, task, round(end, 2), tuple(names), (),
                        tuple(f.items))
