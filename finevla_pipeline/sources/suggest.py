"""Field-map suggestions from dimension names (used by ``finevla sources inspect``).

Names are grouped into parts: an arm side (``left``/``right`` prefixes), a body part (head,
neck, torso, waist, base, wheel, odom) and a role (gripper/finger/hand, an EEF pose ending in
x y z qx qy qz qw, or joints). Each run of names with the same part becomes one slice; state
and action slices with the same part are paired. With no names, the width decides: a known
preset (14: ALOHA) or one joint slice to split by hand.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

POSE_SUFFIX = ("x", "y", "z", "qx", "qy", "qz", "qw")
BODY = {"head": "head", "neck": "head", "torso": "torso", "waist": "torso", "chest": "torso",
        "base": "base", "wheel": "base", "odom": "base", "mobile": "base"}
GRIPPER_WORDS = ("gripper", "finger", "hand", "claw", "jaw")
PRESET_BY_WIDTH = {14: "aloha_14"}


@dataclass(frozen=True)
class Part:
    arm: str  # main | left | right | head | torso | base
    role: str  # joint | gripper | eef

    @property
    def name(self) -> str:
        base = self.arm if self.arm != "main" else ""
        role = {"joint": "arm" if self.arm in ("main", "left", "right") else "joints",
                "gripper": "gripper", "eef": "eef"}[self.role]
        return f"{base}_{role}" if base else role


def _tokens(name: str) -> list[str]:
    """``kLeftShoulderPitch`` / ``left_shoulder.pitch`` -> ``[k, left, shoulder, pitch]``."""
    spaced = re.sub(r"([a-z0-9])([A-Z])", r"\1 \2", name)
    return [t for t in re.split(r"[^a-z0-9]+", spaced.lower()) if t]


def part_of(name: str) -> Part:
    toks = _tokens(name)
    arm = "main"
    for t in toks:
        if t in ("left", "l") or t.startswith("left"):
            arm = "left"
        elif t in ("right", "r") or t.startswith("right"):
            arm = "right"
    for t in toks:
        for word, body in BODY.items():
            if t.startswith(word):
                return Part(body, "joint")
    if any(w in t for t in toks for w in GRIPPER_WORDS):
        return Part(arm, "gripper")
    return Part(arm, "joint")


def _runs(names: list[str]) -> list[tuple[Part, int, int]]:
    """(part, start, stop) runs; 7 names ending in a pose's suffixes form one eef run."""
    runs: list[tuple[Part, int, int]] = []
    i = 0
    while i < len(names):
        window = [_tokens(n)[-1] if _tokens(n) else "" for n in names[i: i + 7]]
        if tuple(window) == POSE_SUFFIX:
            runs.append((Part(part_of(names[i]).arm, "eef"), i, i + 7))
            i += 7
            continue
        p = part_of(names[i])
        if runs and runs[-1][0] == p and runs[-1][2] == i:
            runs[-1] = (p, runs[-1][1], i + 1)
        else:
            runs.append((p, i, i + 1))
        i += 1
    return runs


def suggest_from_names(state: list[str] | None, action: list[str] | None, state_dim: int,
                       action_dim: int) -> tuple[dict, list[str]]:
    """(field map dict, notes). Notes say what was guessed and must be checked."""
    notes: list[str] = []
    if state_dim == 0:
        return {}, ["no state dimensions found: nothing to map yet"]
    if not state:
        return suggest_from_width(state_dim, action_dim)
    s_runs = _runs(state)
    a_runs = _runs(action) if action else []
    if not action and action_dim == state_dim:
        a_runs = s_runs
        notes.append("action names are missing; assumed the action has the state's layout")
    slices, used = [], set()
    for part, a, b in s_runs:
        sl: dict = {"name": _unique(part.name, used), "arm": part.arm, "kind": part.role,
                    "state": {"start": a, "stop": b, "tag": "abs_quat" if part.role == "eef"
                              else "abs_joint"}}
        match = next(((x, y) for p, x, y in a_runs if p == part and
                      (part.role == "eef" or y - x == b - a)), None)
        if match:
            sl["action"] = {"start": match[0], "stop": match[1],
                            "tag": "abs_quat" if part.role == "eef" else "abs_joint"}
        if part.role == "gripper":
            sl.update(gripper_open=0.0, gripper_closed=1.0)
            notes.append(f"{sl['name']}: set gripper_open/gripper_closed to the values this "
                         "robot records (0/1 guessed)")
        slices.append(sl)
    notes.append("tags assume absolute joint/pose values; use delta_* or rel_* where the "
                 "action is relative")
    return {"description": "suggested by finevla sources inspect; check it", "slices": slices}, notes


def _unique(name: str, used: set[str]) -> str:
    out, k = name, 2
    while out in used:
        out, k = f"{name}_{k}", k + 1
    used.add(out)
    return out


def suggest_from_width(state_dim: int, action_dim: int) -> tuple[dict, list[str]]:
    preset = PRESET_BY_WIDTH.get(state_dim) if state_dim == action_dim else None
    if preset:
        return {"preset": preset}, [(f"names are null; {state_dim} dims matches the {preset} "
                                     "preset (check the order in the dataset's docs)")]
    sl: dict = {"name": "arm", "arm": "main", "kind": "joint",
                "state": {"start": 0, "stop": state_dim, "tag": "abs_joint"}}
    if action_dim == state_dim:
        sl["action"] = {"start": 0, "stop": action_dim, "tag": "abs_joint"}
    notes = [(f"names are null: one joint slice of all {state_dim} state dims is a placeholder; "
              "split it per arm, gripper, head, torso and base (docs/canonicalization.md, "
              "'Heads, torsos and mobile bases')")]
    return {"description": "placeholder: split per body part", "slices": [sl]}, notes
