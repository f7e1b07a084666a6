"""The ground truth the oracle judges against: typed GT steps and one episode's scene,
read through :func:`finevla_policy.sim.recording.load_ground_truth` (the one reader)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from finevla_pipeline.review.oracle.common import COLOURS, NOUNS, OracleError
from finevla_policy.sim.recording import (
    GROUND_TRUTH_FILE,
    EpisodeTruth,
    episode_truth,
    load_ground_truth,
    load_tcp_tracks,
)
from finevla_policy.vocab import direction_words, norm_rotation

__all__ = ["GROUND_TRUTH_FILE", "GTStep", "GroundTruth", "Truth", "truth_from_row",
           "truth_of"]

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
        return direction_words(self.f("trajectory_orientation", "translation_direction"))

    @property
    def extent(self) -> float:
        return float(self.f("trajectory_orientation", "extent_m", 0.0) or 0.0)

    @property
    def yaw(self) -> float:
        """Signed yaw change (deg, counterclockwise > 0); 0 when the GT gives no yaw."""
        if norm_rotation(self.f("trajectory_orientation", "rotation_direction")) == "other":
            return 0.0
        try:
            return float(self.f("trajectory_orientation", "rotation_angle_deg", 0.0) or 0.0)
        except (TypeError, ValueError):
            return 0.0

    @property
    def rotation(self) -> str | None:
        return norm_rotation(self.f("trajectory_orientation", "rotation_direction"))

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
    record: EpisodeTruth | None = None  # the typed GT row (variant, labels, ...) when known
    tcp: dict[str, Any] | None = None  # arm -> recorded TCP pose per frame (T, 7), if read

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



def truth_of(rec: EpisodeTruth) -> Truth | None:
    """The oracle's view of one typed GT record; None without structured step facts."""
    steps = [GTStep(i, s.name, s.arm, s.start, s.end, dict(s.facts))
             for i, s in enumerate(rec.steps)]
    if not steps or not any(s.facts for s in steps):
        return None  # no structured facts: nothing the oracle can judge against
    return Truth(rec.episode_index, steps, rec.fps, list(rec.objects), list(rec.zones), rec)


def truth_from_row(r: dict[str, Any]) -> Truth | None:
    """A :class:`Truth` from one row (dict) of ``ground_truth.parquet``."""
    return truth_of(episode_truth(r))


@dataclass
class GroundTruth:
    by_episode: dict[int, EpisodeTruth]
    tcp: dict[int, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def load(cls, dataset_dir: Path) -> GroundTruth:
        """The GT table, plus the recorded TCP tracks when the dataset has its frames."""
        try:
            return cls(load_ground_truth(dataset_dir), load_tcp_tracks(dataset_dir))
        except FileNotFoundError as err:
            raise OracleError(f"{err} (written by finevla_policy.sim)") from err
        except ValueError as err:
            raise OracleError(str(err)) from err

    def truth(self, episode_index: int) -> Truth | None:
        r = self.by_episode.get(episode_index)
        t = None if r is None else truth_of(r)
        if t is not None:
            t.tcp = self.tcp.get(episode_index)
        return t
